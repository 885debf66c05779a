"""The one dataclass loader: defaults, then a base, then a YAML document, then ``key=value`` overrides.

Every coto component states its settings as one ``@dataclass`` (fields made by :func:`coto_config.options.option`)
and every command, node and study builds it here, once, at the top::

    from coto_config.loading import load_dataclass
    env = load_dataclass(CarFlagRunConfig, 'sim.yaml', overrides=['goal_region=ring'], section='env')
    ppo = load_dataclass(PPOConfig, 'config/learner.yaml', section='ppo', overrides=['n_steps=1024'])

Where the values come from (later wins): the class's defaults, ``base`` (an instance of the class), the document
(a YAML file or a mapping), the overrides. A document is either flat (the fields themselves), or holds the
component under ``section``, or is a ROS 2 params file (``<node or /**>: {ros__parameters: {...}}``): then the
section is read from its nested block or its dotted ``section.field`` names, and without a section only the
parameters that are fields count (a node's own parameters, such as a frame name, are not the component's). A
flat document without the section is the component itself (``coto train --config`` takes a file of PPOConfig
fields as well as a learner params file).

Rules (each violation is a ``ValueError`` in one line naming the key, with the closest valid one):

* unknown keys are refused: a typo never passes silently;
* values are converted to the field's annotated type: an int is taken for a float, a bool never for a number;
  ``key=value`` strings are parsed as YAML scalars (``3``, ``0.5``, ``1e-3``, ``true``, ``ring``, ``[64, 64]``),
  and a float field takes ``1e-3`` also where YAML 1.1 leaves it a string; ``typing.Literal`` fields take only
  their values;
* nested dataclass fields are filled from nested mappings, and dotted override keys (``planner.horizon=30``)
  address them.

Pure Python: PyYAML and the standard library only.
"""
from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal, Optional, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from coto_config.options import closest_name

__all__ = ['load_dataclass', 'dataclass_from_dict', 'dataclass_to_dict', 'parse_overrides', 'read_document',
           'component_values']

T = TypeVar('T')

Source = Union[None, str, os.PathLike, Mapping[str, Any]]
Overrides = Union[None, Mapping[str, Any], Iterable[str]]

_EXPONENT_NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')
_ROS_PARAMETERS = 'ros__parameters'


def load_dataclass(cls: type[T], source: Source = None, overrides: Overrides = None,
                   section: Optional[str] = None, base: Optional[T] = None) -> T:
    """``cls`` from its defaults, then ``base``, then ``source``, then ``overrides`` (later wins).

    Args:
        cls: a dataclass type.
        source: None (nothing), a path to a YAML file, or a mapping (see the module doc for the layouts).
        overrides: a mapping ``{'a.b': value}`` or ``'a.b=value'`` strings (values parsed as YAML scalars).
        section: the component's key in the document; a flat document without it is the component itself.
        base: an instance of ``cls`` to start from instead of the defaults.
    """
    fields = {spec.name for spec in dataclasses.fields(cls) if spec.init}
    values = component_values(read_document(source), section, fields)
    merged = {key: value for key, value in dataclass_to_dict(base).items() if key in fields} if base is not None else {}
    for key, value in values.items():
        _set_dotted(merged, key, value)
    for dotted_key, value in parse_overrides(overrides).items():
        _set_dotted(merged, dotted_key, value)
    return dataclass_from_dict(cls, merged)


def read_document(source: Source) -> Mapping[str, Any]:
    """The mapping a YAML file (or an already parsed mapping) holds; ValueError in one line for a file that
    cannot be read, is not YAML or holds something else than a mapping."""
    if source is None:
        return {}
    if isinstance(source, Mapping):
        return source
    path = os.fspath(source)
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ValueError(f'cannot read {path}: {error.strerror or error}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'{path} is not valid YAML: {" ".join(str(error).split())}') from None
    if document is None:
        return {}
    if not isinstance(document, Mapping):
        raise ValueError(f'{path} must hold a mapping, got {type(document).__name__}')
    return document


def component_values(document: Mapping[str, Any], section: Optional[str] = None,
                     fields: Optional[Iterable[str]] = None) -> dict[str, Any]:
    """The values of one component in ``document``: its ``section`` (nested, or dotted ``section.field`` keys in
    a ROS params file), or else the whole flat mapping (a document without the section is the component itself).
    In a ROS params file without a section only the parameters named in ``fields`` are taken, and with a section
    only that section (none: no values)."""
    ros_blocks = [value[_ROS_PARAMETERS] for value in document.values()
                  if isinstance(value, Mapping) and isinstance(value.get(_ROS_PARAMETERS), Mapping)]
    if ros_blocks:
        parameters: dict[str, Any] = {}
        for block in ros_blocks:
            parameters.update(block)
        if section is None:
            known = set(fields) if fields is not None else set(parameters)
            return {key: value for key, value in parameters.items() if key in known}
        values = dict(_section(parameters, section))
        prefix = section + '.'
        values.update({key[len(prefix):]: value for key, value in parameters.items() if key.startswith(prefix)})
        return values
    if section is not None and section in document:
        return dict(_section(document, section))
    return dict(document)


def _section(document: Mapping[str, Any], section: str) -> Mapping[str, Any]:
    block = document.get(section)
    if block is None:
        return {}
    if not isinstance(block, Mapping):
        raise ValueError(f'{section} must be a mapping of settings, got {block!r}')
    return block


def dataclass_from_dict(cls: type[T], data: Mapping[str, Any], _path: str = '') -> T:
    """Instantiate dataclass ``cls`` from ``data``, converting and validating each value."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f'{cls!r} is not a dataclass')
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        parts = []
        for name in unknown:
            close = closest_name(str(name), fields)
            parts.append(f'{_path}{name}' + (f' (did you mean {_path}{close}?)' if close else ''))
        raise ValueError(f'{cls.__name__} has no setting {", ".join(parts)}')
    kwargs = {name: _convert(hints[name], value, _path + name) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as error:
        message = str(error)           # the class's own checks name it (check_options: 'Cls.field must ...')
        raise ValueError(message if message.startswith(cls.__name__) else f'{cls.__name__}: {message}') from error


def dataclass_to_dict(instance: Any) -> dict[str, Any]:
    """Plain nested dict of a dataclass instance (tuples become lists), ready for ``yaml.safe_dump``."""
    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return value
    return plain(instance)


def parse_overrides(overrides: Overrides) -> dict[str, Any]:
    """Overrides as ``{dotted_key: value}``: a mapping as it is, ``'k=v'`` strings with ``v`` parsed as a YAML
    scalar (``1e-3`` is a number). The one ``key=value`` parser of coto (``--set``, ``--extra``, variants)."""
    if overrides is None:
        return {}
    if isinstance(overrides, Mapping):
        return dict(overrides)
    if isinstance(overrides, str):
        raise ValueError('overrides must be a list of "key=value" strings, not a single string')
    parsed: dict[str, Any] = {}
    for item in overrides:
        key, sep, raw = str(item).partition('=')
        if not sep or not key.strip():
            raise ValueError(f'override {item!r} is not of the form key=value')
        parsed[key.strip()] = parse_scalar(raw)
    return parsed


def parse_scalar(raw: str) -> Any:
    """A YAML scalar, except that '1e-3' is a number (PyYAML's YAML 1.1 reads it as a string)."""
    if not raw.strip():
        return ''
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        return raw
    if isinstance(value, str) and _EXPONENT_NUMBER.fullmatch(value.strip()):
        return float(value)
    return value


def _set_dotted(target: dict[str, Any], dotted_key: str, value: Any) -> None:
    *parents, leaf = str(dotted_key).split('.')
    node = target
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ValueError(f'override {dotted_key!r}: {part!r} is not a nested section')
        node = child
    if isinstance(value, Mapping) and isinstance(node.get(leaf), dict):
        for key, item in value.items():
            _set_dotted(node[leaf], key, item)
    else:
        node[leaf] = dict(value) if isinstance(value, Mapping) else value


def _convert(annotation: Any, value: Any, path: str) -> Any:
    """Convert ``value`` to ``annotation`` or raise ValueError mentioning ``path``."""
    origin = get_origin(annotation)
    if annotation is Any:
        return value
    if origin is Literal:
        allowed = get_args(annotation)
        if value not in allowed:
            raise ValueError(f'{path} must be one of {", ".join(map(repr, allowed))}, got {value!r}')
        return value
    if origin in (Union, types.UnionType):
        options = get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, path)
            except ValueError as error:
                errors.append(str(error))
        raise ValueError('; '.join(errors))
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f'{path} must be a mapping for {annotation.__name__}, got {value!r}')
        return dataclass_from_dict(annotation, value, _path=path + '.')
    if origin in (tuple, list) or annotation in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{path} must be a list, got {value!r}')
        args = get_args(annotation)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ValueError(f'{path} must have {len(args)} elements, got {len(value)}')
            return tuple(_convert(a, v, f'{path}[{i}]') for i, (a, v) in enumerate(zip(args, value)))
        item_type = args[0] if args else Any
        items = [_convert(item_type, v, f'{path}[{i}]') for i, v in enumerate(value)]
        return tuple(items) if (origin or annotation) is tuple else items
    if origin in (dict, Mapping, typing.Mapping) or annotation is dict:
        if not isinstance(value, Mapping):
            raise ValueError(f'{path} must be a mapping, got {value!r}')
        return dict(value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f'{path} must be true or false, got {value!r}')
    if annotation is float:
        if isinstance(value, str) and _EXPONENT_NUMBER.fullmatch(value.strip()):
            return float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{path} must be a number, got {value!r}')
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ValueError(f'{path} must be an integer, got {value!r}')
        return int(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f'{path} must be a string, got {value!r}')
        return value
    return value
