"""The one way a coto component states its settings: a dataclass whose fields carry :func:`option` metadata.

Each field says what it means (description), in which unit, within which range or among which choices, and
whether a running node may take a new value (``runtime``). The ROS parameters (:mod:`coto_ros.parameters`,
``declare_config``), the command line (:func:`add_arguments`, :func:`changes_from_arguments`), the loader
(:mod:`coto_config.loading`) and validation (:func:`check_options`) all read these numbers, so they cannot
drift apart::

    @dataclass
    class WatchdogConfig:
        timeout_s: float = option(0.2, 'brake when no command arrived for this long', unit='s', low=0.01,
                                  high=10.0, runtime=True)

Pure Python: the cores import it (a planner, a trainer, a test) without rclpy; only the standard library.
"""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import functools
import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Optional, Sequence

__all__ = ['Option', 'option', 'option_of', 'option_fields', 'default_of', 'value_type', 'describe', 'check_value',
           'check_options', 'canonical_choice', 'in_range', 'range_text', 'closest_name', 'refuse_unknown_names', 'flatten_parameters',
           'add_arguments', 'check_arguments', 'changes_from_arguments']

#: The key of a field's :class:`Option` in its ``dataclasses.Field.metadata``.
METADATA_KEY = 'coto_option'


@dataclass(frozen=True)
class Option:
    """What a setting means and which values it takes (a field's metadata, see :func:`option`)."""

    description: str
    unit: str = ''                                 # SI unit ('s', 'm', 'm/s'); '' for counts, names, switches
    low: Optional[float] = None                    # inclusive numeric range; None: unbounded on that side
    high: Optional[float] = None                   # (a ROS parameter gets a range only with both ends)
    choices: Optional[tuple[str, ...]] = None      # the only values a string setting takes
    runtime: bool = False                          # a running node applies a new value (else read-only)
    kind: Optional[type] = None                    # the value type where the default (None) does not say it
    aliases: Optional[tuple[tuple[str, str], ...]] = None   # (old name, choice) pairs still taken for a choice


def option(default: Any, description: str, *, unit: str = '', low: Optional[float] = None,
           high: Optional[float] = None, choices: Optional[Sequence[str]] = None, runtime: bool = False,
           kind: Optional[type] = None, aliases: Optional[Mapping[str, str]] = None) -> Any:
    """A ``dataclasses.field`` with its :class:`Option` metadata. A list default is copied for each instance
    (as ``default_factory``), so no two configurations share one. ``kind``: the type of an option whose default
    is None ("not given"), which then takes None or a value of that type. ``aliases``: old names of choices,
    still taken (and turned into the choice) by :func:`check_value`, the flags and the parameters."""
    if default is None and kind is None:
        raise ValueError(f'option {description!r} defaults to None: give its kind')
    if aliases and (choices is None or not set(aliases.values()) <= set(choices)):
        raise ValueError(f'option {description!r}: every alias must name one of its choices')
    metadata = {METADATA_KEY: Option(description, unit, low, high, tuple(choices) if choices else None, runtime,
                                     kind, tuple(sorted(aliases.items())) if aliases else None)}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def option_of(spec: dataclasses.Field) -> Option:
    """The :class:`Option` of a field made by :func:`option` (KeyError for any other field)."""
    return spec.metadata[METADATA_KEY]


def option_fields(config_class: type) -> list[dataclasses.Field]:
    """The fields of ``config_class`` that are options (in declaration order)."""
    return [spec for spec in dataclasses.fields(config_class) if METADATA_KEY in spec.metadata]


def default_of(spec: dataclasses.Field) -> Any:
    """The default value of a field (a fresh copy for a ``default_factory`` one)."""
    return spec.default_factory() if spec.default is dataclasses.MISSING else spec.default


def value_type(spec: dataclasses.Field) -> type:
    """The Python type of a field's values: its ``kind``, else that of its default (bool, int, float, str, list or
    tuple)."""
    return option_of(spec).kind or type(default_of(spec))


def describe(spec: dataclasses.Field) -> str:
    """The description of a field with its unit, ``... [s]``, unless the text already names it."""
    meta = option_of(spec)
    if meta.unit and f'[{meta.unit}]' not in meta.description:
        return f'{meta.description} [{meta.unit}]'
    return meta.description


def check_value(owner: str, spec: dataclasses.Field, value: Any) -> Any:
    """``value`` for field ``spec`` of ``owner`` (a class name, for the message), as the field's type
    (an int where a float is expected becomes a float); ValueError naming the field when it is of another
    type, outside the range or not one of the choices."""
    expected, meta = value_type(spec), option_of(spec)
    if value is None and meta.kind is not None:
        return value                                   # "not given"
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if expected in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{owner}.{spec.name} must be a list, got {value!r}')
    elif type(value) is not expected:
        raise ValueError(f'{owner}.{spec.name} must be {expected.__name__}, got {value!r}')
    if expected in (int, float) and not in_range(meta, value):
        raise ValueError(f'{owner}.{spec.name} must be {range_text(meta)}, got {value!r}')
    value = canonical_choice(meta, value)
    if meta.choices is not None and value not in meta.choices:
        close = closest_name(str(value), meta.choices)
        raise ValueError(f'{owner}.{spec.name} must be one of {", ".join(meta.choices)}, got {value!r}'
                         + (f' (did you mean {close!r}?)' if close else ''))
    return value


def canonical_choice(meta: Option, value: Any) -> Any:
    """The choice an old name (an alias) stands for; any other value as it is."""
    return dict(meta.aliases).get(value, value) if meta.aliases and isinstance(value, str) else value


def in_range(meta: Option, value: float) -> bool:
    """``value`` is finite and within the option's range (an open end bounds nothing)."""
    return math.isfinite(value) and (meta.low is None or value >= meta.low) and \
        (meta.high is None or value <= meta.high)


def range_text(meta: Option) -> str:
    """'in [low, high]', '>= low', '<= high' or 'finite'."""
    if meta.low is not None and meta.high is not None:
        return f'in [{meta.low}, {meta.high}]'
    if meta.low is not None:
        return f'>= {meta.low}'
    return f'<= {meta.high}' if meta.high is not None else 'finite'


def check_options(config: Any) -> None:
    """Check every option of the dataclass instance ``config`` (type, range, choices) in place: the first
    bad one raises ValueError. Call it from ``__post_init__``."""
    owner = type(config).__name__
    for spec in option_fields(type(config)):
        checked = check_value(owner, spec, getattr(config, spec.name))
        if checked is not getattr(config, spec.name):
            object.__setattr__(config, spec.name, checked)     # works on frozen dataclasses too


def closest_name(name: str, names: Iterable[str]) -> Optional[str]:
    """The valid name a misspelt ``name`` most likely meant, or None when none is close."""
    close = difflib.get_close_matches(name, sorted(names), n=1, cutoff=0.6)
    return close[0] if close else None


def refuse_unknown_names(owner: str, given: Iterable[str], known: Iterable[str]) -> None:
    """ValueError in one line naming each of ``given`` that is not in ``known``, with the closest valid one."""
    known = set(known)
    unknown = sorted(set(given) - known)
    if not unknown:
        return
    parts = []
    for name in unknown:
        close = closest_name(name, known)
        parts.append(f'{name!r}' + (f' (did you mean {close!r}?)' if close else ''))
    raise ValueError(f"{owner} has no parameter {', '.join(parts)}")


def flatten_parameters(values: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """A params file's nested ``ros__parameters`` mapping as ROS names it: ``{'env': {'physics_dt': x}}`` ->
    ``{'env.physics_dt': x}``."""
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


# ---------------------------------------------------------------------------------------------- command line
def _flag_help(spec: dataclasses.Field) -> str:
    """The description with unit, the range and the default (an option whose default is None, "not given",
    says in its description what that means)."""
    meta, default = option_of(spec), default_of(spec)
    text = describe(spec)
    if meta.choices is None and (meta.low is not None or meta.high is not None):
        text += f'; {range_text(meta)}'
    return text if default is None else f"{text} (default: {default if default != '' else repr('')})"


def add_arguments(parser: Any, config_class: type, flags: Mapping[str, tuple[str | tuple[str, ...], Optional[str]]],
                  dest_prefix: str = '', defaults: bool = False, required: Iterable[str] = ()) -> None:
    """Add one option per entry of ``flags`` (field name -> (flag or flags, metavar)) to ``parser`` (an
    ArgumentParser or an argument group): typed as the field, its help the field's description with unit,
    range or choices and default; a bool field that defaults to False is a switch (``store_true``).

    Each option defaults to None, "not given", so that a config file or preset below it is not overridden by a
    default (see :func:`changes_from_arguments`); with ``defaults`` to the field's default instead, for a
    command whose options are the whole configuration. The fields named in ``required`` must be given."""
    specs = {spec.name: spec for spec in option_fields(config_class)}
    required = set(required)
    for name, (flag, metavar) in flags.items():
        spec = specs[name]
        meta, names = option_of(spec), (flag,) if isinstance(flag, str) else tuple(flag)
        default = default_of(spec) if defaults else None
        extra = {'required': True} if name in required else {}
        if value_type(spec) is bool:
            if default_of(spec) is not False:
                raise ValueError(f'{config_class.__name__}.{name}: a switch must default to False')
            parser.add_argument(*names, dest=dest_prefix + name, action='store_true',
                                default=False if defaults else None, help=describe(spec), **extra)
        elif meta.choices is not None:
            # An old name is taken and stands for its choice (the help lists the choices only).
            parser.add_argument(*names, dest=dest_prefix + name, choices=meta.choices, default=default,
                                type=functools.partial(canonical_choice, meta),
                                metavar='{' + ','.join(meta.choices) + '}', help=_flag_help(spec), **extra)
        else:
            parser.add_argument(*names, dest=dest_prefix + name, type=value_type(spec), default=default,
                                metavar=metavar, help=_flag_help(spec), **extra)


def check_arguments(arguments: argparse.Namespace | Mapping[str, Any], config_class: type,
                    flags: Mapping[str, tuple[str, Optional[str]]], dest_prefix: str = '') -> None:
    """ValueError in the command line's terms (``--steps must be >= 1, got 0``) for the first option given in
    ``arguments`` outside its field's range."""
    values = vars(arguments) if isinstance(arguments, argparse.Namespace) else dict(arguments)
    specs = {spec.name: spec for spec in option_fields(config_class)}
    for name, (flag, _) in flags.items():
        flag = flag if isinstance(flag, str) else flag[0]
        value, meta = values.get(dest_prefix + name), option_of(specs[name])
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not in_range(meta, value):
            raise ValueError(f'{flag} must be {range_text(meta)}, got {value}')


def changes_from_arguments(arguments: argparse.Namespace | Mapping[str, Any], names: Iterable[str],
                           dest_prefix: str = '') -> dict[str, Any]:
    """The fields among ``names`` that the parsed ``arguments`` (from :func:`add_arguments`) set:
    field name -> value, for ``dataclasses.replace`` over whatever the defaults, a file or a preset gave."""
    values = vars(arguments) if isinstance(arguments, argparse.Namespace) else dict(arguments)
    return {name: values[dest_prefix + name] for name in names if values.get(dest_prefix + name) is not None}
