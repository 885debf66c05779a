"""The arbiter executable on its own: refused configurations, no sim at start, and a prompt clean exit on
SIGINT and SIGTERM while it waits for a sim (real time, where it reports the sim absent meanwhile)."""
from __future__ import annotations

import math
import signal

import pytest

from test_graph_support import START_TIMEOUT, NodeProcess, Probe

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from coto_arbiter.arbiter_node import ArbiterNode  # noqa: E402
from coto_interfaces.msg import CarCommand, Decision  # noqa: E402

pytestmark = pytest.mark.graph

EXIT_TIMEOUT = 15.0


@pytest.mark.parametrize('name, value, message', [
    ('executor', 'bogus', 'executor must be one of'),
    ('mode', 'greedy', "ArbitrationConfig.mode must be one of coto, to, policy, got 'greedy'"),
    ('odom_frame', '', 'odom_frame must not be empty'),
])
def test_bad_parameters_are_refused_with_the_reason(name, value, message):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ValueError, match=message):
            ArbiterNode(context=context, parameter_overrides=[Parameter(name, value=value)])
    finally:
        rclpy.try_shutdown(context=context)


def test_the_executable_exits_2_on_a_bad_configuration(tmp_path):
    arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', tmp_path, parameters={'mode': 'greedy'})
    assert arbiter.wait(EXIT_TIMEOUT * 2) == 2
    assert "arbiter: invalid configuration: ArbitrationConfig.mode must be one of coto, to, policy, got 'greedy'" in arbiter.log()


def test_a_misspelt_parameter_is_refused_with_the_closest_name(tmp_path):
    """`planer_timeout: 0.05` in a params file: one line naming it and the valid name, exit 2 (it used to be
    ignored, the node running with its default deadline)."""
    arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', tmp_path, parameters={'planer_timeout': 0.05})
    assert arbiter.wait(EXIT_TIMEOUT * 2) == 2
    assert ("arbiter: invalid configuration: node 'arbiter' has no parameter 'planer_timeout' "
            "(did you mean 'planner_timeout_s'?)") in arbiter.log()
    assert 'Traceback' not in arbiter.log()


def test_the_renamed_pipelining_parameter_is_refused_with_its_new_name_and_old_mode_names_are_taken(tmp_path):
    arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', tmp_path, parameters={'look_ahead': False})
    assert arbiter.wait(EXIT_TIMEOUT * 2) == 2
    assert ("arbiter: invalid configuration: node 'arbiter' has no parameter 'look_ahead' "
            "(renamed: it is 'pipeline_requests' now)") in arbiter.log()
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = ArbiterNode(context=context, parameter_overrides=[Parameter('mode', value='to-only')])
        assert node.mode.label == 'to' and node.arbitration.mode == 'to'
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_parameter_change_at_run_time_is_refused_not_ignored():
    """The arbiter reads its parameters at start-up: set_parameters answers successful=False with the reason
    (it used to answer True and keep deciding with the old mode) and the value stays what the node uses."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = ArbiterNode(context=context)
        for parameter in (Parameter('mode', value='to-only'), Parameter('planner_timeout_s', value=0.05)):
            result = node.set_parameters([parameter])[0]
            assert not result.successful and 'read-only' in result.reason
        assert node.get_parameter('mode').value == 'coto' and node.mode.label == 'coto'
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_lock_step_without_a_sim_exits_1_after_the_startup_timeout(tmp_path):
    arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', tmp_path, namespace='/no_sim_here',
                          parameters={'startup_timeout_s': 1.0})
    assert arbiter.wait(EXIT_TIMEOUT * 2) == 1, arbiter.log()
    assert 'not available after 1.0 s' in arbiter.log()


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_real_time_without_a_sim_says_so_and_exits_cleanly_on_a_signal(tmp_path, signum):
    namespace = f'/lonely_{signum}'
    probe = Probe('lonely_probe')
    decisions = probe.subscribe(Decision, f'{namespace}/decision')
    commands = probe.subscribe(CarCommand, f'{namespace}/cmd')
    arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', tmp_path, namespace=namespace,
                          parameters={'lock_step': False})
    try:
        assert probe.wait_until(lambda: len(decisions) >= 2, START_TIMEOUT, [arbiter]), arbiter.log()
        with probe.condition:
            records = list(decisions.messages)
        for record in records:
            assert record.winner == CarCommand.SOURCE_UNKNOWN and 'sim absent' in record.degraded_reason
            assert math.isnan(record.to_reward) and not record.to_available and not record.rl_available
        assert len(commands) == 0
        assert arbiter.stop(signum, timeout=EXIT_TIMEOUT) == 0, arbiter.log()
        assert 'Traceback' not in arbiter.log()
    finally:
        arbiter.kill()
        probe.close()
