"""Malformed input on the real-time arbiter's subscribed topics (`observation`, `car_state`, `goal`):
property-based (hypothesis), at least 1000 malformed control steps sent to one long-lived arbiter, with a
real planner and learner behind it and this test standing in for the sim.

Each control step is the sim's triple (observation, car state, goal with one stamp); a malformed one has NaN
or +-inf in some field, huge values, a state in another frame, or a goal in another frame (or none). Whatever
arrives, the arbiter must decide the step with a bounded, finite command, say in the decision record which side
refused the input (the planner rejects a bad state or goal, the learner a bad observation, the arbiter itself a
goal that is not in odom: it plans toward the previous valid goal instead), never die, and decide the next valid
step with both candidates again. (No `simulate` service here: the arbiter then executes the TO's command
and says the shadow simulation is unavailable.)
"""
from __future__ import annotations

import math
import os

import pytest

rclpy = pytest.importorskip('rclpy')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from coto_interfaces.msg import CarCommand, CarState, Decision, Observation  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402

from graph_harness import NodeProcess, Probe, node_environment, wait_until, write_fresh_policy  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

EXAMPLES = 1000
NAMESPACE = f'/fuzz_arbiter_{os.getpid()}'
OBSERVATION_FIELDS = ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
DECIDE_TIMEOUT = 30.0         # deadlines are 2 s; the rest is a loaded machine's scheduling
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
non_finite = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf])
huge = st.sampled_from([1e300, -1e300, 1.7976931348623157e308, 1e20, -1e8])


class FakeSim:
    """Publishes one control step's observation, state and goal, as the sim does (one stamp for all three)."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.observation = probe.node.create_publisher(Observation, 'observation', qos)
        self.state = probe.node.create_publisher(CarState, 'car_state', qos)
        self.goal = probe.node.create_publisher(PointStamped, 'goal', qos)
        self.step = 0

    def publish(self, observation: dict, state: dict, goal: tuple[float, float], state_frame: str = 'odom',
                goal_frame: str = 'odom') -> int:
        self.step += 1
        stamp = self.probe.node.get_clock().now().to_msg()
        o = Observation(episode=1, step=self.step, **{k: float(v) for k, v in observation.items()})
        o.header.stamp, o.header.frame_id = stamp, 'odom'
        s = CarState(**{k: float(v) for k, v in state.items()})
        s.header.stamp, s.header.frame_id = stamp, state_frame
        g = PointStamped()
        g.header.stamp, g.header.frame_id = stamp, goal_frame
        g.point.x, g.point.y = float(goal[0]), float(goal[1])
        # State and goal first: the observation completes the step.
        self.state.publish(s)
        self.goal.publish(g)
        self.observation.publish(o)
        return self.step


@pytest.fixture(scope='module')
def arbiter(tmp_path_factory):
    root = tmp_path_factory.mktemp('fuzz_arbiter')
    ns = ['-r', f'__ns:={NAMESPACE}']
    env = node_environment()
    nodes = [
        NodeProcess('planner', 'planner', ns + ['-p', 'time_budget_s:=1.0'], root, env=env),
        NodeProcess('learner', 'learner', ns + ['-p', f'policy_file:={write_fresh_policy(root / "policy.pt")}'], root,
                    env=env),
        # Generous deadlines: this is about what gets decided, not how fast.
        NodeProcess('arbiter', 'arbiter', ns + ['-p', 'lock_step:=false', '-p', 'deterministic:=true',
                                                '-p', 'planner_timeout_s:=2.0', '-p', 'learner_timeout_s:=2.0',
                                                '-p', 'simulate_timeout_s:=0.05', '-p', 'control_period_s:=1.0'],
                    root, env=env),
    ]
    for node in nodes:
        node.start()
    probe = Probe('fuzz_arbiter_probe', NAMESPACE)
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    decisions = probe.subscribe(Decision, 'decision', reliable)
    commands = probe.subscribe(CarCommand, 'cmd', 1000)
    sim = FakeSim(probe)
    try:
        yield nodes[2], probe, sim, decisions, commands
    finally:
        probe.close()
        for node in reversed(nodes):
            assert node.interrupt() == 0, node.log()[-3000:]


VALID_OBSERVATION = {'distance_to_goal': 3.2, 'heading_error': 0.3, 'steering_angle': 0.0, 'vx': 1.0, 'vy': 0.0,
                     'yaw_rate': 0.0, 'steering_rate': 0.0}
VALID_STATE = {'x': 0.0, 'y': 0.0, 'yaw': 0.0, 'steering_angle': 0.0, 'vx': 1.0, 'vy': 0.0, 'yaw_rate': 0.0,
               'steering_rate': 0.0}


def decision_for(probe, decisions, step: int):
    found = [d for _, d in probe.snapshot(decisions) if d.step == step and d.winner != CarCommand.SOURCE_UNKNOWN]
    return found[-1] if found else None


def decide(probe, sim, decisions, *args, **kwargs) -> Decision:
    step = sim.publish(*args, **kwargs)
    assert wait_until(lambda: decision_for(probe, decisions, step) is not None, DECIDE_TIMEOUT, poll=0.001), \
        f'step {step} was never decided'
    return decision_for(probe, decisions, step)


def wait_ready(node, probe, sim, decisions) -> None:
    """Until the arbiter hears our steps and decides one with both candidates (the planner and the learner
    start slower than the arbiter subscribes)."""
    assert wait_until(lambda: sim.observation.get_subscription_count() > 0 and sim.goal.get_subscription_count() > 0
                      and sim.state.get_subscription_count() > 0, 60.0), node.log()

    def both_answer() -> bool:
        step = sim.publish(VALID_OBSERVATION, VALID_STATE, (3.0, 1.0))
        wait_until(lambda: decision_for(probe, decisions, step) is not None, 2.0)
        d = decision_for(probe, decisions, step)
        return d is not None and d.to_available and d.rl_available
    assert wait_until(both_answer, 90.0, poll=0.1), node.log()


def assert_bounded(command: CarCommand) -> None:
    assert math.isfinite(command.velocity) and abs(command.velocity) <= 3.0, command
    assert math.isfinite(command.steering_angle) and abs(command.steering_angle) <= 0.7, command


@st.composite
def malformed_steps(draw):
    """(observation, state, goal, state frame, goal frame, which sides must refuse)."""
    observation, state, goal = dict(VALID_OBSERVATION), dict(VALID_STATE), [3.0, 1.0]
    frame = goal_frame = 'odom'
    defects = draw(st.sets(st.sampled_from(['observation', 'state', 'goal', 'frame', 'goal_frame']), min_size=1))
    refused = set()
    if 'observation' in defects:
        for name in draw(st.sets(st.sampled_from(OBSERVATION_FIELDS), min_size=1)):
            observation[name] = draw(non_finite)
        refused.add('learner')
    if 'state' in defects:
        for name in draw(st.sets(st.sampled_from(STATE_FIELDS), min_size=1)):
            state[name] = draw(st.one_of(non_finite, huge) if name in ('x', 'y') else non_finite)
        refused.add('planner')
    if 'goal' in defects:
        goal[draw(st.integers(0, 1))] = draw(st.one_of(non_finite, huge.filter(lambda v: abs(v) > 1e6)))
    if 'frame' in defects:
        frame = draw(st.sampled_from(['map', 'base_link', 'world']))
        refused.add('planner')
    if 'goal_frame' in defects:
        # The arbiter refuses the goal itself: the planner never sees it, and plans toward the previous goal.
        goal_frame = draw(st.sampled_from(['map', 'base_link', 'world', '']))
        refused.add('arbiter')
    elif 'goal' in defects:
        refused.add('planner')
    return observation, state, tuple(goal), frame, goal_frame, refused


# 2 x EXAMPLES real decisions, nearly every one after a cold solve (each example moves the goal): 205 s on this
# machine one hour and more than 300 s (pytest.ini's default) the next. The work is fixed, its time is the CPU's.
@pytest.mark.timeout(1200)
def test_malformed_control_steps_are_decided_safely_and_the_next_valid_one_normally(arbiter):
    node, probe, sim, decisions, commands = arbiter
    wait_ready(node, probe, sim, decisions)
    sent = [0]

    @FUZZ
    @given(bad=malformed_steps(), x=st.floats(-5.0, 5.0))
    def fuzz(bad, x):
        observation, state, goal, frame, goal_frame, refused = bad
        sent[0] += 1
        d = decide(probe, sim, decisions, observation, state, goal, state_frame=frame, goal_frame=goal_frame)
        assert_bounded(d.executed)
        assert d.winner in (CarCommand.SOURCE_TO, CarCommand.SOURCE_RL, CarCommand.SOURCE_FALLBACK), d
        if 'learner' in refused:
            assert not d.rl_available and 'learner rejected' in d.degraded_reason, d.degraded_reason
        if 'planner' in refused:
            assert not d.planner_success and 'planner rejected' in d.degraded_reason, d.degraded_reason
            assert not d.to_available or d.planner_degraded     # at most the previous plan, shifted
        if 'arbiter' in refused:
            assert "refused: the car state is in 'odom'; planning toward the previous goal" in d.degraded_reason, \
                d.degraded_reason
        else:
            assert 'refused: the car state is in' not in d.degraded_reason, d.degraded_reason
        # The next valid step: both candidates again, from wherever the car is.
        state_ok = dict(VALID_STATE, x=x)
        ok = decide(probe, sim, decisions, VALID_OBSERVATION, state_ok, (x + 3.0, 1.0))
        assert ok.to_available and ok.rl_available and ok.planner_success and not ok.planner_degraded, ok
        assert_bounded(ok.executed)
    fuzz()
    assert sent[0] >= EXAMPLES and node.alive
    # What was published on cmd is what the records say was executed.
    published = {(c.header.stamp.sec, c.header.stamp.nanosec) for _, c in probe.snapshot(commands)}
    executed = [d.executed for _, d in probe.snapshot(decisions) if d.winner != CarCommand.SOURCE_UNKNOWN]
    assert wait_until(lambda: len(probe.snapshot(commands)) >= len(executed), 30.0)
    assert all((c.header.stamp.sec, c.header.stamp.nanosec) in published for c in executed[-100:])
    assert all(math.isfinite(c.velocity) and abs(c.velocity) <= 3.0 for _, c in probe.snapshot(commands))


def same_command(a: CarCommand, b: CarCommand, tolerance: float = 1e-3) -> bool:
    return abs(a.velocity - b.velocity) <= tolerance and abs(a.steering_angle - b.steering_angle) <= tolerance


@pytest.mark.parametrize('frame', ['map', ''])
def test_a_goal_in_another_frame_is_not_planned_for(arbiter, frame):
    """A goal stamped in map (the state is in odom), or in no frame at all, is refused: the record says so
    naming both frames, the arbiter warns, and the planner is asked toward the previous valid goal instead."""
    node, probe, sim, decisions, _ = arbiter
    wait_ready(node, probe, sim, decisions)
    previous, elsewhere = (3.0, 1.0), (-4.0, 2.0)
    # Two steps toward the previous goal from one state: the second is warm-started from the first, as the
    # refused step's plan will be. Same state, same goal, same warm start: the same command.
    decide(probe, sim, decisions, VALID_OBSERVATION, VALID_STATE, previous)
    reference = decide(probe, sim, decisions, VALID_OBSERVATION, VALID_STATE, previous)
    d = decide(probe, sim, decisions, VALID_OBSERVATION, VALID_STATE, elsewhere, goal_frame=frame)
    stamped = f"stamped in frame {frame!r}" if frame else 'without a frame_id'
    assert f"goal {stamped} refused: the car state is in 'odom'; planning toward the previous goal" \
        in d.degraded_reason, d.degraded_reason
    assert d.to_available and d.planner_success and not d.planner_degraded, d
    assert same_command(d.to_command, reference.to_command), (d.to_command, reference.to_command)
    # The warning (throttled: an earlier refusal may have spoken for this one).
    assert wait_until(lambda: "refused: the car state is in 'odom' (" in node.log(), 30.0), node.log()[-3000:]
    # The same goal in odom is taken, and planning toward it commands something else: the refused step's
    # command did not come from the goal in map.
    accepted = decide(probe, sim, decisions, VALID_OBSERVATION, VALID_STATE, elsewhere)
    assert 'refused' not in accepted.degraded_reason and accepted.planner_success, accepted.degraded_reason
    assert not same_command(accepted.to_command, reference.to_command, tolerance=0.05), \
        (accepted.to_command, reference.to_command)
    # And the goal in odom is the one in force now.
    again = decide(probe, sim, decisions, VALID_OBSERVATION, VALID_STATE, previous, goal_frame='map')
    assert "planning toward the previous goal" in again.degraded_reason
    assert same_command(again.to_command, accepted.to_command, tolerance=0.05), (again.to_command,
                                                                                accepted.to_command)
