"""coto's `ros2` stand-in (scripts/ros2-shim/ros2, used only where no real ros2cli exists): the verbs the README
sends people to, with ros2cli's syntax and output, against a running real-time sim."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from graph_harness import REPO, NodeProcess, node_environment  # noqa: E402

pytestmark = pytest.mark.graph

SHIM = REPO / 'scripts' / 'ros2-shim' / 'ros2'
NAMESPACE = f'/shim_{os.getpid()}'


@pytest.fixture(scope='module')
def sim(tmp_path_factory):
    environment = node_environment(udp_only=True)
    node = NodeProcess('sim', 'sim', ['-r', f'__ns:={NAMESPACE}', '-p', 'real_time:=true'],
                       tmp_path_factory.mktemp('shim'), env=environment).start()
    try:
        yield environment
    finally:
        assert node.interrupt() == 0, node.log()[-3000:]


def ros2(environment, *args: str, duration: float | None = None, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(environment, ROS2_SHIM_DISCOVERY_TIMEOUT='30')
    if duration is not None:
        env['ROS2_SHIM_DURATION'] = str(duration)
    result = subprocess.run([sys.executable, str(SHIM), *args], env=env, capture_output=True, text=True, timeout=120)
    if check:
        assert result.returncode == 0, result.stdout + result.stderr
    return result


def test_param_get_set_describe_list(sim):
    node = f'{NAMESPACE}/sim'
    assert ros2(sim, 'param', 'get', node, 'real_time').stdout.strip() == 'Boolean value is: True'
    described = ros2(sim, 'param', 'describe', node, 'watchdog_timeout_s').stdout
    assert described.startswith('Parameter name: watchdog_timeout_s\n  Type: double\n  Description: ')
    assert 'Min value: 0.01' in described and 'Max value: 10.0' in described
    assert ros2(sim, 'param', 'set', node, 'watchdog_timeout_s', '0.5').stdout.strip() == 'Set parameter successful'
    assert ros2(sim, 'param', 'get', node, 'watchdog_timeout_s').stdout.strip() == 'Double value is: 0.5'
    refused = ros2(sim, 'param', 'set', node, 'seed', '3', check=False)
    assert refused.returncode == 1 and 'Setting parameter failed' in refused.stderr and 'read-only' in refused.stderr
    assert '  env.episode_steps' in ros2(sim, 'param', 'list', node).stdout.splitlines()
    assert ros2(sim, 'param', 'get', '/no_such_node', 'x', check=False).stderr.strip() == 'Node not found'


def test_topic_info_echo_hz(sim):
    info = ros2(sim, 'topic', 'info', f'{NAMESPACE}/odom').stdout
    assert info.startswith('Type: nav_msgs/msg/Odometry\nPublisher count: 1\n')
    goal = ros2(sim, 'topic', 'echo', f'{NAMESPACE}/goal', '--once').stdout     # latched: arrives at once
    assert goal.startswith('header:\n  stamp:\n    sec: ') and '  frame_id: odom\npoint:\n  x: ' in goal
    assert goal.rstrip().endswith('---')
    tf = ros2(sim, 'topic', 'echo', f'{NAMESPACE}/tf', '--once').stdout
    assert tf.startswith('transforms:\n- header:\n    stamp:\n') and '  child_frame_id: base_link\n' in tf
    rates = [float(line.split(': ')[1]) for line in
             ros2(sim, 'topic', 'hz', f'{NAMESPACE}/odom', duration=4.0).stdout.splitlines()
             if line.startswith('average rate: ')]
    assert rates and all(10.0 < rate < 30.0 for rate in rates), rates      # the sim's 20 Hz, on a loaded machine


def test_service_call(sim, tmp_path):
    called = ros2(sim, 'service', 'call', f'{NAMESPACE}/reset', 'coto_interfaces/srv/Reset', '{seed: 3}').stdout
    assert 'requester: making request: coto_interfaces.srv.Reset_Request(seed=3)' in called
    assert 'response:\ncoto_interfaces.srv.Reset_Response(success=True' in called
    bad = ros2(sim, 'service', 'call', f'{NAMESPACE}/reset', 'coto_interfaces/srv/Reset', '{sead: 3}', check=False)
    assert bad.returncode == 1 and "has no field 'sead'" in bad.stderr


def test_interface_show_and_a_verb_it_lacks(sim):
    shown = ros2(sim, 'interface', 'show', 'coto_interfaces/msg/CarCommand').stdout
    assert 'uint8 SOURCE_TO=2' in shown and 'float64 velocity' in shown
    unknown = ros2(sim, 'interface', 'show', 'coto_interfaces/msg/NoSuchThing', check=False)
    assert unknown.returncode == 1 and 'Unknown interface' in unknown.stderr
    lacking = ros2(sim, 'bag', 'record', check=False)
    assert lacking.returncode == 1 and 'not provided by coto' in lacking.stderr


def test_lists_are_complete_on_the_first_try_with_the_default_discovery_wait(sim):
    """No daemon remembers the graph: each list waits until discovery settles. The first try, with the defaults,
    already lists the running sim's topics (with their types under -t) and services."""
    def first_try(*args: str) -> str:
        result = subprocess.run([sys.executable, str(SHIM), *args], env=dict(sim), capture_output=True, text=True,
                                timeout=120)
        assert result.returncode == 0 and 'may be incomplete' not in result.stderr, result.stdout + result.stderr
        return result.stdout
    topics = first_try('topic', 'list').splitlines()
    assert {f'{NAMESPACE}/odom', f'{NAMESPACE}/observation', f'{NAMESPACE}/goal'} <= set(topics), topics
    typed = first_try('topic', 'list', '-t').splitlines()
    assert f'{NAMESPACE}/odom [nav_msgs/msg/Odometry]' in typed, typed
    services = first_try('service', 'list').splitlines()
    assert {f'{NAMESPACE}/reset', f'{NAMESPACE}/step', f'{NAMESPACE}/simulate'} <= set(services), services
    assert f'{NAMESPACE}/sim' in first_try('node', 'list').splitlines()
