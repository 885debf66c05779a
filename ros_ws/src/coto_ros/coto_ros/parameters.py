"""A node's ROS parameters, declared from its configuration dataclass (:mod:`coto_config.options`).

    self.config = declare_config(self, SimNodeConfig, on_change=self._apply)
    self.env_config = declare_config(self, CarFlagRunConfig, prefix='env.', description_prefix='CarFlagRun: ')

Each option becomes a parameter ``<prefix><field>`` with its default and a full descriptor: the description
(with its unit), the range as ``floating_point_range`` / ``integer_range``, the choices as
``additional_constraints``, and ``read_only`` unless the option is ``runtime``. rclpy refuses out-of-range
values and any change of a read-only parameter ("Trying to set a read-only parameter: <name>.") by itself;
a change of a runtime option builds a new configuration (so the dataclass checks it: type, choices,
cross-field rules) and is handed to the node's ``on_change``, which applies it or refuses it by raising
ValueError (the reason the caller of set_parameters reads). So no parameter is ever accepted and then ignored.
"""
from __future__ import annotations

import array
import dataclasses
from typing import Any, Callable, Optional, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from coto_config.options import default_of, describe, option_fields, option_of, value_type

__all__ = ['declare_config', 'descriptor_of', 'parameter_defaults']

T = TypeVar('T')


def descriptor_of(spec: dataclasses.Field, description_prefix: str = '') -> ParameterDescriptor:
    """The ROS parameter descriptor of an option: description with unit, range, choices, read-only."""
    meta = option_of(spec)
    descriptor = ParameterDescriptor(description=description_prefix + describe(spec), read_only=not meta.runtime)
    kind, bounded = value_type(spec), meta.low is not None and meta.high is not None   # ROS has no open range
    if bounded and kind is int:
        descriptor.integer_range = [IntegerRange(from_value=int(meta.low), to_value=int(meta.high), step=1)]
    elif bounded and kind is float:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(meta.low),
                                                              to_value=float(meta.high), step=0.0)]
    if meta.choices is not None:
        descriptor.additional_constraints = 'one of: ' + ', '.join(meta.choices)
    return descriptor


def parameter_defaults(config_class: type, prefix: str = '') -> dict[str, Any]:
    """parameter name -> default as ROS holds it (a tuple as a list)."""
    return {prefix + spec.name: _to_ros(default_of(spec)) for spec in option_fields(config_class)}


def _to_ros(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _from_ros(spec: dataclasses.Field, value: Any) -> Any:
    """A parameter's value as the field holds it: ROS gives arrays as array.array or list, and a float field
    may be given an integer by a caller of set_parameters that bypassed the type check (it is not here).
    Whether the value is valid is the dataclass's to say (its ``__post_init__``), with its own messages."""
    if isinstance(value, (array.array, list, tuple)):
        return value_type(spec)(value.tolist() if isinstance(value, array.array) else value)
    if value_type(spec) is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def declare_config(node: Node, config_class: type[T], *, prefix: str = '', description_prefix: str = '',
                   on_change: Optional[Callable[[T, frozenset[str]], None]] = None,
                   build: Optional[Callable[[dict[str, Any]], T]] = None) -> T:
    """Declare every option of ``config_class`` on ``node`` as parameter ``prefix + name`` and return the
    configuration the parameters give (defaults, params files, ``-p``), built and validated by the class.

    Raises ValueError naming the option for a value the class refuses (its ``__post_init__`` checks them:
    ``check_options`` for the metadata's types, ranges and choices, and whatever else it needs). When the
    class has runtime options, a set-parameters callback builds the configuration a change of them gives and
    passes it, with the names of the changed fields, to ``on_change`` (which may refuse it by raising
    ValueError); without
    ``on_change`` runtime options are not allowed (they would be accepted and ignored). ``build`` makes the
    configuration from field name -> value where the class has a loader of its own (``from_dict``, with its
    conversions and messages); the default is the class itself.
    """
    build = build or (lambda values: config_class(**values))
    specs = {spec.name: spec for spec in option_fields(config_class)}
    owner = config_class.__name__
    for name, spec in specs.items():
        node.declare_parameter(prefix + name, _to_ros(default_of(spec)), descriptor_of(spec, description_prefix))
    values = {name: _from_ros(spec, node.get_parameter(prefix + name).value) for name, spec in specs.items()}
    current = [build(values)]
    runtime = {prefix + name: name for name, spec in specs.items() if option_of(spec).runtime}
    if not runtime:
        return current[0]
    if on_change is None:
        raise TypeError(f'{owner} has runtime options {sorted(runtime.values())}: declare_config needs the '
                        'on_change that applies them')

    def on_set_parameters(parameters: list) -> SetParametersResult:
        # Read-only options never get here: rclpy refuses them, and out-of-range values, first.
        changes = {runtime[p.name]: p.value for p in parameters if p.name in runtime}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            changes = {name: _from_ros(specs[name], value) for name, value in changes.items()}
            changed = build({**{name: getattr(current[0], name) for name in specs}, **changes})   # checked there
            on_change(changed, frozenset(changes))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        current[0] = changed
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set_parameters)
    return current[0]
