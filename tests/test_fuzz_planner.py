"""Malformed input for the `planner` node's `plan` service: property-based (hypothesis), at least 1000 malformed
requests back to back to one long-lived node process, each followed by a valid request that must still be
planned.

Malformed: NaN or +-inf in any state field or in the goal, a state stamped in another frame than `odom`.
Huge but finite values are well-formed input the planner must survive: velocities, rates and the steering
angle at any magnitude are planned for (clamped or unused); positions, yaw and goals beyond what any
odometry gives are refused with a reason (they once hung the solver, or broke it for every later request:
the two regression tests at the end, each on a planner process of its own).
"""
from __future__ import annotations

import math
import os

import pytest

rclpy = pytest.importorskip('rclpy')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from coto_interfaces.srv import Plan  # noqa: E402

from graph_harness import NodeProcess, Probe, node_environment  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

EXAMPLES = 1000
NAMESPACE = f'/fuzz_planner_{os.getpid()}'
HORIZON = 20                  # the planner's default horizon_steps
STATE_FIELDS = ('x', 'y', 'yaw', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
#: Fields whose magnitude the planner clamps or ignores (any finite value is fine) vs. poses (bounded here).
FREE_FIELDS = ('steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate')
POSE_BOUND = 100.0
ANSWER_TIMEOUT = 15.0         # generous: one cold solve with escape starts is ~10 ms, 1 s on a loaded box
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

non_finite = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf])
any_finite = st.floats(allow_nan=False, allow_infinity=False)
pose_value = st.floats(min_value=-POSE_BOUND, max_value=POSE_BOUND)
wrong_frame = st.one_of(st.sampled_from(['map', 'base_link', 'world', ' odom', 'odom ', 'ODOM', '/odom']),
                        st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                                min_size=1, max_size=30).filter(lambda frame: frame != 'odom'))


def request(state: dict, goal: tuple[float, float], frame: str = 'odom', cold_start: bool = False) -> Plan.Request:
    message = Plan.Request(cold_start=cold_start)
    message.state.header.frame_id = frame
    for name, value in state.items():
        setattr(message.state, name, float(value))
    message.goal.x, message.goal.y = (float(v) for v in goal)
    return message


@st.composite
def well_formed(draw) -> dict:
    return {name: draw(any_finite if name in FREE_FIELDS else pose_value) for name in STATE_FIELDS}


@st.composite
def malformed_requests(draw) -> tuple[Plan.Request, list[str]]:
    """A request with at least one defect, and the words an error message may name it by."""
    state = draw(well_formed())
    goal = [draw(pose_value), draw(pose_value)]
    frame = draw(st.sampled_from(['odom', '']))
    defects = draw(st.sets(st.sampled_from(STATE_FIELDS + ('goal_x', 'goal_y', 'frame')), min_size=1, max_size=3))
    words = []
    for defect in defects:
        if defect == 'frame':
            frame = draw(wrong_frame)
            words.append('frame')
        elif defect.startswith('goal_'):
            goal[defect == 'goal_y'] = draw(non_finite)
            words.append('goal')
        else:
            state[defect] = draw(non_finite)
            words.append(defect)
    return request(state, tuple(goal), frame, draw(st.booleans())), words


def assert_planned(response: Plan.Response) -> None:
    """A usable answer: success, a bounded command, finite numbers (degraded is allowed: solver trouble)."""
    assert response.success, response.message
    command = response.command
    assert math.isfinite(command.velocity) and abs(command.velocity) <= 3.0, command
    assert math.isfinite(command.steering_angle) and abs(command.steering_angle) <= 0.7, command
    assert math.isfinite(response.solve_time) and response.solve_time >= 0.0


@pytest.fixture(scope='module')
def planner(tmp_path_factory):
    # time_budget_s: this is not a speed test; a solve over budget would only be flagged degraded.
    node = NodeProcess('planner', 'planner', ['-r', f'__ns:={NAMESPACE}', '-p', 'time_budget_s:=1.0'],
                       tmp_path_factory.mktemp('fuzz_planner'), env=node_environment()).start()
    probe = Probe('fuzz_planner_probe', NAMESPACE)
    try:
        yield node, probe, probe.client(Plan, 'plan', timeout=60.0)
    finally:
        probe.close()
        assert node.interrupt() == 0, node.log()[-3000:]


def call(probe, client, message):
    response = probe.call(client, message, timeout=ANSWER_TIMEOUT)
    assert response is not None, f'plan did not answer within {ANSWER_TIMEOUT} s'
    return response


VALID = request({'x': 0.0, 'y': 0.0, 'yaw': 0.0}, (3.0, 1.0))


def test_malformed_plan_requests_are_refused_and_planning_goes_on(planner):
    node, probe, client = planner
    assert_planned(call(probe, client, VALID))
    sent = [0]

    @FUZZ
    @given(bad=malformed_requests(), x=st.floats(-5.0, 5.0), y=st.floats(-5.0, 5.0), cold=st.booleans())
    def fuzz(bad, x, y, cold):
        message, words = bad
        sent[0] += 1
        refused = call(probe, client, message)
        assert not refused.success and any(word in refused.message for word in words), (words, refused.message)
        assert not refused.path.poses and not refused.planned_velocities and not refused.planned_steering_angles
        # The next valid request is planned (warm or cold), from wherever the car is.
        response = call(probe, client, request({'x': x, 'y': y, 'yaw': 0.5}, (x + 3.0, y - 1.0), cold_start=cold))
        assert_planned(response)
        assert response.solver_success, response.status
    fuzz()
    assert sent[0] >= EXAMPLES and node.alive


#: A position, yaw or goal coordinate: mostly plausible, often absurd (any finite double).
extreme_pose_value = st.one_of(pose_value, any_finite, st.sampled_from([1.7976931348623157e308, -1e8, 1e20, 5e-324]))


def test_extreme_but_finite_states_are_answered_or_refused(planner):
    node, probe, client = planner
    sent, refused = [0], [0]

    @FUZZ
    @given(state=well_formed(), pose=st.tuples(extreme_pose_value, extreme_pose_value, extreme_pose_value),
           goal=st.tuples(extreme_pose_value, extreme_pose_value), cold=st.booleans(),
           frame=st.sampled_from(['odom', '']))
    def fuzz(state, pose, goal, cold, frame):
        sent[0] += 1
        state.update(x=pose[0], y=pose[1], yaw=pose[2])
        response = call(probe, client, request(state, goal, frame, cold))
        if response.success:
            assert_planned(response)
        else:   # refused, saying why: no odometry gives such a pose or goal
            refused[0] += 1
            assert 'outside the plannable range' in response.message, (state, goal, response.message)
        recovered = call(probe, client, request({'x': 0.0, 'y': 0.0, 'yaw': 0.0}, (3.0, 1.0), cold_start=True))
        assert_planned(recovered)
        assert recovered.solver_success, recovered.status
    fuzz()
    assert sent[0] >= EXAMPLES and node.alive
    assert 0 < refused[0] < sent[0], refused      # both kinds were exercised


# ------------------------------------------------------------------ planner bugs found by fuzzing
def test_plan_response_carries_every_stage_command(planner):
    """What the arbiter's degraded path shifts through when the planner is late (Plan.srv)."""
    _, probe, client = planner
    response = call(probe, client, request({'x': 0.0, 'y': 0.0, 'yaw': 0.0}, (3.0, 1.0), cold_start=True))
    assert_planned(response)
    velocities, steering_angles = response.planned_velocities, response.planned_steering_angles
    assert len(velocities) == len(steering_angles) == HORIZON
    assert (velocities[0], steering_angles[0]) == (response.command.velocity, response.command.steering_angle)
    assert all(math.isfinite(v) and math.isfinite(d) and abs(v) <= 3.0 and abs(d) <= 0.7
               for v, d in zip(velocities, steering_angles))


@pytest.fixture
def disposable_planner(tmp_path):
    """A planner of its own (UDP only, so that SIGKILL leaves nothing behind): these requests break it."""
    namespace = f'{NAMESPACE}_{tmp_path.name}'
    node = NodeProcess('planner', 'planner', ['-r', f'__ns:={namespace}', '-p', 'time_budget_s:=1.0'], tmp_path,
                       env=node_environment(udp_only=True)).start()
    probe = Probe('fuzz_planner_disposable_probe', namespace)
    try:
        client = probe.client(Plan, 'plan', timeout=60.0)
        assert_planned(call(probe, client, VALID))     # warm from here on
        yield probe, client
    finally:
        probe.close()
        if node.alive:
            node.kill()


def test_far_away_state_gets_an_answer_or_a_refusal(disposable_planner):
    probe, client = disposable_planner
    response = probe.call(client, request({'x': 1e8, 'y': 0.0, 'yaw': 0.0}, (3.0, 1.0)), timeout=10.0)
    assert response is not None, 'no answer within 10 s: the planner is stuck in the solver'
    assert not response.success and 'outside the plannable range' in response.message, response.message
    assert_planned(call(probe, client, VALID))


def test_a_huge_goal_does_not_break_later_plans(disposable_planner):
    probe, client = disposable_planner
    refused = call(probe, client, request({'x': 0.0, 'y': 0.0, 'yaw': 0.0}, (-1.7e308, 1.7e308), cold_start=True))
    assert not refused.success and 'outside the plannable range' in refused.message, refused.message
    response = call(probe, client, request({'x': 0.0, 'y': 0.0, 'yaw': 0.0}, (3.0, 1.0), cold_start=True))
    assert_planned(response)
    assert response.solver_success, response.status
