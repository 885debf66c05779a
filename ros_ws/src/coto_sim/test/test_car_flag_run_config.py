"""CarFlagRunConfig through the one loader (coto_config.loading): files, sections, overrides and its checks."""
import pytest

from coto_sim.car_flag_run import CarFlagRunConfig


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
