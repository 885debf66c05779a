"""The generic dataclass configuration loader shared by the coto packages."""

from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest
import yaml

from coto_sim.car_flag_run import CarFlagRunConfig
from coto_sim.config import dataclass_to_dict, load_dataclass, parse_overrides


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
    assert load_dataclass(Outer, path, section='missing') == Outer()


def test_round_trip_through_dict():
    config = Outer(name='x', weights=(3.0, 4.0), inner=Inner(horizon=5))
    assert load_dataclass(Outer, dataclass_to_dict(config)) == config


@pytest.mark.parametrize('data,message', [
    ({'sacle': 2.0}, 'unknown configuration key'),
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


def test_car_flag_run_config_helpers_and_validation(tmp_path):
    path = tmp_path / 'sim.yaml'
    path.write_text('env:\n  goal_region: ring\n  episode_steps: 100\n')
    config = CarFlagRunConfig.from_yaml(path, section='env', overrides=['reward_gamma=0.99'])
    assert (config.goal_region, config.episode_steps, config.reward_gamma) == ('ring', 100, 0.99)
    assert config.control_dt == pytest.approx(0.05)
    assert CarFlagRunConfig.from_dict({'max_velocity': 2}).max_velocity == 2.0
    with pytest.raises(ValueError, match='max_velocity must be a positive'):
        CarFlagRunConfig(max_velocity=-1.0)
    with pytest.raises(ValueError, match='goal_ring_min_distance'):
        CarFlagRunConfig(goal_ring_min_distance=6.0)
    with pytest.raises(ValueError, match='reward_gamma'):
        CarFlagRunConfig.from_dict({'reward_gamma': 1.5})
    with pytest.raises(ValueError, match="goal_region must be one of"):
        CarFlagRunConfig.from_dict({'goal_region': 'circle'})
