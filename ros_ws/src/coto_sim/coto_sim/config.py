"""Typed configuration: dataclasses filled from dicts, YAML files and ``key=value`` overrides.

This module is deliberately generic so that every coto package (sim, planner, learner, arbiter, cli)
configures its components the same way: one ``@dataclass`` per component holds the defaults of
docs/design.md, and :func:`load_dataclass` overlays a YAML file (or an already parsed mapping) and then
command-line style overrides on top of them::

    from coto_sim.config import load_dataclass
    cfg = load_dataclass(CarFlagRunConfig, 'sim.yaml', overrides=['goal_region=ring'], section='env')

Rules (all violations raise ``ValueError`` naming the offending key):

* unknown keys are rejected (a typo must never be silently ignored);
* values are converted to the field's annotated type: ``int`` -> ``float`` is allowed, ``bool`` is
  never taken for a number, strings from ``key=value`` overrides are parsed as YAML scalars
  (``3``, ``0.5``, ``1e-3``, ``true``, ``ring``); ``typing.Literal`` fields accept only their listed values;
* nested dataclass fields are filled recursively from nested mappings, and dotted override keys
  (``planner.horizon=30``) address them.

The module has no dependency beyond PyYAML and the standard library, and never imports rclpy.
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

__all__ = ['load_dataclass', 'dataclass_from_dict', 'dataclass_to_dict', 'parse_overrides']

T = TypeVar('T')

Source = Union[None, str, os.PathLike, Mapping[str, Any]]
Overrides = Union[None, Mapping[str, Any], Iterable[str]]

_EXPONENT_NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')


def load_dataclass(cls: type[T], source: Source = None, overrides: Overrides = None,
                   section: str | None = None) -> T:
    """Build ``cls`` from its defaults, then ``source``, then ``overrides`` (later wins).

    Args:
        cls: a dataclass type.
        source: ``None`` (defaults only), a path to a YAML file, or a mapping.
        overrides: a mapping ``{'a.b': value}`` or an iterable of ``'a.b=value'`` strings; string
            values are parsed as YAML scalars.
        section: if given, only ``source[section]`` is used (e.g. one component's block of a shared
            YAML file). A missing section means "no values from the file".
    """
    data = _read_source(source)
    if section is not None:
        if not isinstance(data, Mapping):
            raise ValueError(f'configuration source must be a mapping to select section {section!r}')
        data = data.get(section) or {}
    if not isinstance(data, Mapping):
        raise ValueError(f'configuration for {cls.__name__} must be a mapping, got {type(data).__name__}')
    merged = _deep_copy_mapping(data)
    for dotted_key, value in parse_overrides(overrides).items():
        _set_dotted(merged, dotted_key, value)
    return dataclass_from_dict(cls, merged)


def dataclass_from_dict(cls: type[T], data: Mapping[str, Any], _path: str = '') -> T:
    """Instantiate dataclass ``cls`` from ``data``, converting and validating each value."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f'{cls!r} is not a dataclass')
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f'unknown configuration key(s) for {cls.__name__}: '
                         f'{", ".join(_path + k for k in unknown)}; valid keys: {", ".join(sorted(fields))}')
    kwargs = {name: _convert(hints[name], value, _path + name) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as error:
        raise ValueError(f'invalid {cls.__name__} configuration: {error}') from error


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
    """Normalise overrides to ``{dotted_key: value}``; ``'k=v'`` strings have ``v`` parsed as YAML."""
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
        parsed[key.strip()] = _parse_scalar(raw)
    return parsed


def _parse_scalar(raw: str) -> Any:
    """YAML scalar, except that '1e-3' is a number (PyYAML's YAML 1.1 reads it as a string)."""
    if not raw.strip():
        return ''
    value = yaml.safe_load(raw)
    if isinstance(value, str) and _EXPONENT_NUMBER.fullmatch(value.strip()):
        return float(value)
    return value


def _read_source(source: Source) -> Any:
    if source is None:
        return {}
    if isinstance(source, Mapping):
        return source
    with open(os.fspath(source), encoding='utf-8') as stream:
        return yaml.safe_load(stream) or {}


def _deep_copy_mapping(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy_mapping(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def _set_dotted(target: dict[str, Any], dotted_key: str, value: Any) -> None:
    *parents, leaf = dotted_key.split('.')
    node = target
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ValueError(f'override {dotted_key!r}: {part!r} is not a nested section')
        node = child
    node[leaf] = value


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
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{path} must be a sequence, got {value!r}')
        args = get_args(annotation)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ValueError(f'{path} must have {len(args)} elements, got {len(value)}')
            return tuple(_convert(a, v, f'{path}[{i}]') for i, (a, v) in enumerate(zip(args, value)))
        item_type = args[0] if args else Any
        items = [_convert(item_type, v, f'{path}[{i}]') for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping, typing.Mapping) or annotation is dict:
        if not isinstance(value, Mapping):
            raise ValueError(f'{path} must be a mapping, got {value!r}')
        return dict(value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f'{path} must be true or false, got {value!r}')
    if annotation is float:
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
