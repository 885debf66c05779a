"""The sim node's parameters: declared with descriptions and ranges, loaded from YAML, bad values refused."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coto_sim.car_flag_run import CarFlagRunConfig  # noqa: E402
from coto_sim.sim_node import SimNode  # noqa: E402

pytestmark = pytest.mark.graph

SIM_PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'coto_sim'
SHIPPED_YAML = SIM_PACKAGE_DIR / 'config' / 'sim.yaml'


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_every_parameter_has_a_description_and_numbers_have_ranges(context):
    node = SimNode(namespace='/sim_params', context=context)
    try:
        names = node.list_parameters([], 10).names
        expected = {f'env.{f.name}' for f in fields(CarFlagRunConfig)} | {
            'real_time', 'watchdog_timeout_s', 'auto_reset', 'seed', 'odom_frame', 'base_frame'}
        assert expected <= set(names)
        for descriptor in node.describe_parameters(sorted(expected)):
            assert len(descriptor.description) > 10, f'{descriptor.name} has no real description'
            if descriptor.type == ParameterType.PARAMETER_DOUBLE:
                assert descriptor.floating_point_range, f'{descriptor.name} has no range'
            if descriptor.type == ParameterType.PARAMETER_INTEGER:
                assert descriptor.integer_range, f'{descriptor.name} has no range'
            if descriptor.name.startswith('env.') or descriptor.name == 'real_time':
                assert descriptor.read_only, f'{descriptor.name} cannot change without rebuilding the world'
        # The defaults are the core's defaults (design.md §1).
        assert node.env.config == CarFlagRunConfig()
        # A dynamic parameter applies at once; a range violation is refused.
        assert node.set_parameters([Parameter('watchdog_timeout_s', value=0.5)])[0].successful
        assert node.watchdog_timeout_s == 0.5
        assert not node.set_parameters([Parameter('watchdog_timeout_s', value=-1.0)])[0].successful
        assert not node.set_parameters([Parameter('env.episode_steps', value=10)])[0].successful
    finally:
        node.destroy_node()


def test_shipped_yaml_matches_the_core_defaults():
    parameters = yaml.safe_load(SHIPPED_YAML.read_text())['/**']['ros__parameters']
    assert CarFlagRunConfig.from_dict(parameters['env']) == CarFlagRunConfig()
    assert set(parameters['env']) == {f.name for f in fields(CarFlagRunConfig)}


def test_yaml_overrides_reach_the_core(context, tmp_path):
    overridden = SHIPPED_YAML.read_text().replace('goal_region: square', 'goal_region: ring') \
        .replace('episode_steps: 200', 'episode_steps: 50')
    params_file = tmp_path / 'sim.yaml'
    params_file.write_text(overridden)
    scoped = Context()
    rclpy.init(context=scoped, args=['--ros-args', '--params-file', str(params_file)])
    try:
        node = SimNode(namespace='/sim_yaml', context=scoped)
        assert (node.env.config.goal_region, node.env.config.episode_steps) == ('ring', 50)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=scoped)


@pytest.mark.parametrize('override,message', [
    ('env.goal_region:=circle', "goal_region must be one of 'square', 'ring'"),
    ('watchdog_timeout_s:=50.0', 'out of range'),
    ('env.goal_ring_min_distance:=9.0', 'goal_ring_min_distance'),
    ('real_tim:=true', "node 'sim' has no parameter 'real_tim' (did you mean 'real_time'?)"),
    ('env.episode_step:=50', "node 'sim' has no parameter 'env.episode_step' (did you mean 'env.episode_steps'?)"),
])
def test_bad_configuration_exits_with_a_one_line_reason(override, message):
    environment = dict(os.environ)
    environment['PYTHONPATH'] = os.pathsep.join(filter(None, [str(SIM_PACKAGE_DIR), environment.get('PYTHONPATH')]))
    result = subprocess.run([sys.executable, '-m', 'coto_sim.sim_node', '--ros-args', '-p', override],
                            env=environment, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and 'Traceback' not in result.stderr


@pytest.mark.parametrize('content,message', [
    ('sim:\n  ros__parameters:\n    real_tim: true\n', "has no parameter 'real_tim' (did you mean 'real_time'?)"),
    ('sim: [ros__parameters:\n  x: {\n', "Couldn't parse params file"),
    (None, "Couldn't parse params file"),                       # no such file
])
def test_a_bad_params_file_exits_with_a_one_line_reason(tmp_path, content, message):
    params = tmp_path / 'sim.yaml'
    if content is not None:
        params.write_text(content)
    environment = dict(os.environ)
    environment['PYTHONPATH'] = os.pathsep.join(filter(None, [str(SIM_PACKAGE_DIR), environment.get('PYTHONPATH')]))
    result = subprocess.run([sys.executable, '-m', 'coto_sim.sim_node', '--ros-args', '--params-file', str(params)],
                            env=environment, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    ours = [line for line in result.stderr.splitlines() if line.startswith('sim: ')]
    assert len(ours) == 1 and message in ours[0] and 'Traceback' not in result.stderr, result.stderr
