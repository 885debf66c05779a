"""Malformed input for the `sim` node: property-based (hypothesis), at least 1000 malformed requests per service
(reset, step, simulate) and 1000 malformed `cmd` messages, sent back to back to one long-lived node process.

Malformed means: NaN or +-inf in a number, a command stamped in another frame than base_link, more
candidates than `max_candidates`; extreme but well-formed values (huge finite numbers, any int64 seed) are
accepted as documented (commands clipped to the bounds, negative seeds unseeded). Each malformed request
must get `success=False` with a message saying what was wrong, each malformed `cmd` must be dropped with a
logged warning, the node must not die, and the next valid request must work as if nothing had happened.
"""
from __future__ import annotations

import math
import os

import pytest

rclpy = pytest.importorskip('rclpy')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from coto_interfaces.msg import CarCommand, StepFeedback  # noqa: E402
from coto_interfaces.srv import Reset, Simulate, Step  # noqa: E402

from graph_harness import NodeProcess, Probe, node_environment, wait_until  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

EXAMPLES = 1000
NAMESPACE = f'/fuzz_sim_{os.getpid()}'
MAX_CANDIDATES = 16           # the node's default
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

finite = st.floats(allow_nan=False, allow_infinity=False)
non_finite = st.sampled_from([math.nan, math.inf, -math.inf, -math.nan])
#: Frames a command must not carry (empty and 'base_link' are the car's frame).
wrong_frame = st.one_of(
    st.sampled_from(['odom', 'map', 'world', 'base_footprint', ' base_link', 'base_link ', 'BASE_LINK', '/base_link']),
    st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'), min_size=1, max_size=30)
    .filter(lambda frame: frame != 'base_link'))
#: CarCommand.SOURCE_* values (0-4) and the other values of its uint8, which the sim refuses.
source = st.integers(min_value=0, max_value=4)
foreign_source = st.integers(min_value=5, max_value=255)


def command(velocity: float, steering: float, frame: str = 'base_link', src: int = CarCommand.SOURCE_EXTERNAL):
    message = CarCommand(velocity=float(velocity), steering_angle=float(steering), source=src)
    message.header.frame_id = frame
    return message


@st.composite
def malformed_commands(draw) -> tuple[CarCommand, set[str]]:
    """A command with at least one defect; returns it with the defects ('finite', 'frame', 'source')."""
    defects = draw(st.sets(st.sampled_from(['velocity', 'steering', 'frame', 'source']), min_size=1))
    velocity = draw(non_finite if 'velocity' in defects else finite)
    steering = draw(non_finite if 'steering' in defects else finite)
    frame = draw(wrong_frame if 'frame' in defects else st.sampled_from(['', 'base_link']))
    kinds = {'frame'} if 'frame' in defects else set()
    if defects & {'velocity', 'steering'}:
        kinds.add('finite')
    if 'source' in defects:
        kinds.add('source')
    return command(velocity, steering, frame, draw(foreign_source if 'source' in defects else source)), kinds


valid_commands = st.builds(command, finite, finite, st.sampled_from(['', 'base_link']), source)


def complaint_matches(message: str, kinds: set[str]) -> bool:
    """The error names one of the defects: a non-finite number or the frame."""
    return any(kind in message for kind in kinds)


def assert_bounded(executed: CarCommand) -> None:
    assert math.isfinite(executed.velocity) and abs(executed.velocity) <= 3.0, executed
    assert math.isfinite(executed.steering_angle) and abs(executed.steering_angle) <= 0.7, executed


# ------------------------------------------------------------------ lock-step: reset, step, simulate
@pytest.fixture(scope='module')
def lock_step(tmp_path_factory):
    # Episodes long enough that fuzzing never runs into a truncation.
    sim = NodeProcess('sim', 'sim', ['-r', f'__ns:={NAMESPACE}', '-p', 'env.episode_steps:=1000000'],
                      tmp_path_factory.mktemp('fuzz_sim'), env=node_environment()).start()
    probe = Probe('fuzz_sim_probe', NAMESPACE)
    try:
        clients = {'reset': probe.client(Reset, 'reset'), 'step': probe.client(Step, 'step'),
                   'simulate': probe.client(Simulate, 'simulate')}
        yield sim, probe, clients
    finally:
        probe.close()
        assert sim.interrupt() == 0, sim.log()[-3000:]


def call(probe, client, request):
    response = probe.call(client, request, timeout=10.0)
    assert response is not None, f'{client.srv_name} did not answer within 10 s'
    return response


def start_episode(probe, clients, seed: int = 7) -> Reset.Response:
    response = call(probe, clients['reset'], Reset.Request(seed=seed))
    assert response.success, response.message
    return response


def test_reset_with_any_int64_seed(lock_step):
    sim, probe, clients = lock_step
    first = start_episode(probe, clients, seed=123)
    sent = [0]

    @FUZZ
    @given(seed=st.integers(min_value=-2**63, max_value=2**63 - 1))
    def fuzz(seed):
        sent[0] += 1
        response = call(probe, clients['reset'], Reset.Request(seed=seed))
        assert response.success, response.message           # negative: unseeded; any other: that seed
        assert all(math.isfinite(getattr(response.observation, name)) for name in
                   ('distance_to_goal', 'heading_error', 'steering_angle', 'vx', 'vy', 'yaw_rate', 'steering_rate'))
    fuzz()
    assert sent[0] >= EXAMPLES and sim.alive
    again = start_episode(probe, clients, seed=123)   # seeding still works: same seed, same episode
    assert (again.goal.point.x, again.goal.point.y) == (first.goal.point.x, first.goal.point.y)
    assert again.observation.distance_to_goal == first.observation.distance_to_goal


def test_step_rejects_malformed_commands_and_steps_on(lock_step):
    sim, probe, clients = lock_step
    start_episode(probe, clients)
    step = [call(probe, clients['step'], Step.Request(command=command(1.0, 0.0))).feedback.step]
    sent = [0]

    @FUZZ
    @given(bad=malformed_commands(), good=valid_commands)
    def fuzz(bad, good):
        bad_command, kinds = bad
        sent[0] += 1
        refused = call(probe, clients['step'], Step.Request(command=bad_command))
        assert not refused.success and complaint_matches(refused.message, kinds), refused.message
        response = call(probe, clients['step'], Step.Request(command=good))
        assert response.success, response.message
        # The refused step changed nothing: the valid one is the very next control step, clipped to the bounds.
        assert response.feedback.step == step[0] + 1
        step[0] = response.feedback.step
        assert_bounded(response.feedback.command)
        assert response.feedback.command.velocity == min(max(good.velocity, -3.0), 3.0)
        assert math.isfinite(response.feedback.reward)
    fuzz()
    assert sent[0] >= EXAMPLES and sim.alive


@st.composite
def malformed_candidate_lists(draw) -> tuple[list[CarCommand], set[str]]:
    """Candidate lists that must be refused: one malformed candidate among valid ones, or too many."""
    if draw(st.integers(0, 9)) == 0:
        count = draw(st.integers(MAX_CANDIDATES + 1, 4 * MAX_CANDIDATES))
        return [draw(valid_commands) for _ in range(count)], {'max_candidates'}
    candidates = draw(st.lists(valid_commands, max_size=4))
    bad, kinds = draw(malformed_commands())
    candidates.insert(draw(st.integers(0, len(candidates))), bad)
    return candidates, kinds


def test_simulate_rejects_malformed_candidates_and_shadowing_stays_exact(lock_step):
    sim, probe, clients = lock_step
    start_episode(probe, clients)
    sent = [0]

    @FUZZ
    @given(bad=malformed_candidate_lists(), pair=st.tuples(valid_commands, valid_commands),
           pick=st.integers(0, 1))
    def fuzz(bad, pair, pick):
        candidates, kinds = bad
        sent[0] += 1
        refused = call(probe, clients['simulate'], Simulate.Request(candidates=candidates))
        assert not refused.success and complaint_matches(refused.message, kinds) and not refused.outcomes, \
            refused.message
        # The next valid shadow simulation works, and executing one of its candidates gives exactly its outcome.
        shadow = call(probe, clients['simulate'], Simulate.Request(candidates=list(pair)))
        assert shadow.success and len(shadow.outcomes) == 2, shadow.message
        executed = call(probe, clients['step'], Step.Request(command=pair[pick]))
        assert executed.success, executed.message
        assert executed.feedback.reward == shadow.outcomes[pick].reward
        assert executed.state.x == shadow.outcomes[pick].state.x and executed.state.y == shadow.outcomes[pick].state.y
    fuzz()
    assert sent[0] >= EXAMPLES and sim.alive


# ------------------------------------------------------------------ real time: the cmd topic
@pytest.fixture(scope='module')
def real_time(tmp_path_factory):
    namespace = NAMESPACE + '_rt'
    sim = NodeProcess('sim_rt', 'sim', ['-r', f'__ns:={namespace}', '-p', 'real_time:=true'],
                      tmp_path_factory.mktemp('fuzz_sim_rt'), env=node_environment()).start()
    probe = Probe('fuzz_sim_rt_probe', namespace)
    try:
        yield sim, probe
    finally:
        probe.close()
        assert sim.interrupt() == 0, sim.log()[-3000:]


def test_malformed_cmd_messages_are_dropped_never_executed(real_time):
    sim, probe = real_time
    feedback = probe.subscribe(StepFeedback, 'step_feedback', 1000)
    publisher = probe.node.create_publisher(CarCommand, 'cmd', 100)
    assert wait_until(lambda: publisher.get_subscription_count() > 0 and probe.snapshot(feedback), 30.0), \
        sim.log()

    def driven_by(velocity: float) -> bool:
        publisher.publish(command(velocity, 0.1))
        recent = probe.snapshot(feedback)[-2:]
        return len(recent) == 2 and all(f.command.velocity == velocity and
                                        f.command.source == CarCommand.SOURCE_EXTERNAL for _, f in recent)
    assert wait_until(lambda: driven_by(1.5), 30.0, poll=0.02), 'a valid cmd stream does not drive the car'
    fuzz_started = len(probe.snapshot(feedback))
    sent = [0]

    @FUZZ
    @given(bad=malformed_commands())
    def fuzz(bad):
        publisher.publish(bad[0])
        sent[0] += 1
    fuzz()
    fuzz_feedback = [f for _, f in probe.snapshot(feedback)[fuzz_started:]]
    # Only malformed commands arrived: the last valid one stays in force until the watchdog, then it brakes;
    # no malformed value is ever executed, and malformed messages never keep the watchdog quiet.
    for f in fuzz_feedback:
        assert (f.command.source == CarCommand.SOURCE_EXTERNAL and f.command.velocity == 1.5) or \
            (f.command.source == CarCommand.SOURCE_FALLBACK and f.command.velocity == 0.0), f.command
    assert wait_until(lambda: probe.snapshot(feedback)[-1][1].command.source == CarCommand.SOURCE_FALLBACK, 30.0)
    assert sent[0] >= EXAMPLES and sim.alive
    assert wait_until(lambda: 'cmd dropped' in sim.log(), 30.0), sim.log()[-2000:]
    assert wait_until(lambda: driven_by(-1.0), 30.0, poll=0.02), 'valid commands are not executed after the fuzz'
