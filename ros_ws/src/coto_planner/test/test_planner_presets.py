"""Named planner presets: paper (PlannerConfig's defaults, Table 1's reference) and the stronger ones."""
import argparse

import pytest

from coto_planner.config import PlannerConfig
from coto_planner.evaluation import PAPER_PRESET, add_planner_arguments, load_preset, planner_config_from_args, \
    preset_names


def parse(argv):
    parser = argparse.ArgumentParser()
    add_planner_arguments(parser)
    return parser.parse_args(argv)


def test_the_paper_preset_is_the_default_config():
    assert PAPER_PRESET in preset_names()
    assert PlannerConfig.from_dict(load_preset(PAPER_PRESET)) == PlannerConfig()
    assert planner_config_from_args(parse(['--planner-preset', 'paper'])) == PlannerConfig()


@pytest.mark.parametrize('name', preset_names())
def test_every_preset_validates(name):
    PlannerConfig.from_dict(load_preset(name))


def test_progress_pinned_pins_the_speed_and_adds_a_running_cost():
    config = planner_config_from_args(parse(['--planner-preset', 'progress-pinned']))
    assert config.acceleration_limited and config.stage_distance_weight > 0 and config.velocity_command_stage > 0


def test_config_file_and_flags_override_single_fields_of_a_preset(tmp_path):
    path = tmp_path / 'planner.yaml'
    path.write_text('horizon_steps: 30\n')
    config = planner_config_from_args(parse(['--planner-preset', 'progress-pinned', '--planner-config', str(path),
                                             '--planner-max-acceleration', '9.0']))
    preset = PlannerConfig.from_dict(load_preset('progress-pinned'))
    assert (config.horizon_steps, config.max_acceleration_mps2) == (30, 9.0)
    assert config.stage_distance_weight == preset.stage_distance_weight
    assert config.velocity_command_stage == preset.velocity_command_stage


def test_an_unknown_preset_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="unknown planner preset 'strong'; known: paper"):
        load_preset('strong')
    with pytest.raises(SystemExit):
        parse(['--planner-preset', 'strong'])
