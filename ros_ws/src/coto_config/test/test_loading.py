"""coto_config.loading: the one dataclass loader and override parser every coto package uses."""

from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest
import yaml

from coto_config.loading import dataclass_to_dict, load_dataclass, parse_overrides


@dataclass
class Inner:
    horizon: int = 20
    dt: float = 0.05


@dataclass
class Outer:
    name: str = 'coto'
    mode: Literal['fast', 'exact'] = 'fast'
    enabled: bool = True
    scale: float = 1.0
    limit: Optional[float] = None
    weights: tuple[float, float] = (1.0, 2.0)
    inner: Inner = field(default_factory=Inner)


def test_defaults_file_then_overrides(tmp_path):
    path = tmp_path / 'cfg.yaml'
    path.write_text(yaml.safe_dump({'component': {'scale': 2, 'inner': {'horizon': 30}}, 'other': {'x': 1}}))
    config = load_dataclass(Outer, path, overrides=['inner.dt=0.1', 'mode=exact', 'limit=3'], section='component')
    assert config == Outer(mode='exact', scale=2.0, limit=3.0, inner=Inner(horizon=30, dt=0.1))
    assert isinstance(config.scale, float)
    # A flat document without the section is the component itself: here it holds other things, refused.
    with pytest.raises(ValueError, match='Outer has no setting component'):
        load_dataclass(Outer, path, section='missing')
    assert load_dataclass(Outer, {'scale': 5}, section='component') == Outer(scale=5.0)


def test_round_trip_through_dict():
    config = Outer(name='x', weights=(3.0, 4.0), inner=Inner(horizon=5))
    assert load_dataclass(Outer, dataclass_to_dict(config)) == config


@pytest.mark.parametrize('data,message', [
    ({'sacle': 2.0}, r'Outer has no setting sacle \(did you mean scale\?\)'),
    ({'inner': {'horizn': 3}}, 'inner.horizn'),
    ({'mode': 'slow'}, "mode must be one of 'fast', 'exact'"),
    ({'enabled': 1}, 'true or false'),
    ({'scale': True}, 'must be a number'),
    ({'scale': 'big'}, 'must be a number'),
    ({'inner': {'horizon': 2.5}}, 'must be an integer'),
    ({'weights': [1.0]}, '2 elements'),
    ({'inner': 3}, 'must be a mapping'),
])
def test_bad_values_are_rejected_with_the_key_named(data, message):
    with pytest.raises(ValueError, match=message):
        load_dataclass(Outer, data)


def test_override_strings_are_yaml_scalars():
    assert parse_overrides(['a=3', 'b=0.5', 'c=true', 'd=ring', 'e.f=-1e-3']) == \
        {'a': 3, 'b': 0.5, 'c': True, 'd': 'ring', 'e.f': -0.001}
    with pytest.raises(ValueError, match='key=value'):
        parse_overrides(['novalue'])
    with pytest.raises(ValueError, match='list'):
        parse_overrides('a=1')


def test_a_ros_params_file_gives_its_section_or_the_fields_it_names(tmp_path):
    path = tmp_path / 'node.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'frame_id': 'odom', 'scale': 4.0, 'component': {'name': 'nested'}, 'component.enabled': False}}}))
    # Without a section: only the parameters that are fields (frame_id is the node's own).
    assert load_dataclass(Outer, path) == Outer(scale=4.0)
    # With one: its nested block and its dotted names.
    assert load_dataclass(Outer, path, section='component') == Outer(name='nested', enabled=False)


def test_a_base_is_overlaid_by_the_document_and_the_overrides():
    base = Outer(name='base', scale=3.0, inner=Inner(horizon=7))
    config = load_dataclass(Outer, {'inner': {'dt': 0.2}}, overrides={'name': 'over'}, base=base)
    assert config == Outer(name='over', scale=3.0, inner=Inner(horizon=7, dt=0.2))


def test_a_float_field_takes_an_exponent_that_yaml_leaves_a_string():
    assert load_dataclass(Outer, {'scale': '1e-06'}).scale == 1e-06


@pytest.mark.parametrize('text,message', [('- a\n- b\n', 'must hold a mapping'), ('a: [\n', 'not valid YAML')])
def test_a_bad_file_is_one_line_naming_it(tmp_path, text, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        load_dataclass(Outer, path)
    assert str(path) in str(error.value) and '\n' not in str(error.value)
    with pytest.raises(ValueError, match='cannot read'):
        load_dataclass(Outer, tmp_path / 'missing.yaml')
