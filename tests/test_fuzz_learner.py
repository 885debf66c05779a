"""Malformed input for the `learner` node: property-based (hypothesis), at least 1000 malformed `act` requests
and 1000 malformed `transition` messages, back to back, to one long-lived learner process in training mode.

* act: observations of the wrong length (empty included), with NaN or +-inf -> `success=False`, no action;
  any 7 finite numbers (huge ones included) -> a finite action within the bounds. The next valid request
  works.
* transition: wrong lengths, NaN or +-inf anywhere, magnitudes no real step has (> 1e6: once accepted, they
  turned every later action into NaN), RL steps without a finite log-prob/value -> dropped with a logged
  warning. Valid transitions, interleaved, are all learned from: the learner's own count
  (LearnerStatus.transitions_received) equals exactly the valid ones we sent, and the PPO + BC updates they
  trigger run, so no malformed message was ever taken in and none stopped training.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from coto_interfaces.msg import CarCommand, LearnerStatus, Transition  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from coto_interfaces.srv import Act  # noqa: E402

from graph_harness import NodeProcess, Probe, node_environment, wait_until, write_fresh_policy  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

EXAMPLES = 1000
NAMESPACE = f'/fuzz_learner_{os.getpid()}'
UPDATE_EVERY = 64
INITIAL_VERSION = 1
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
RL, TO = CarCommand.SOURCE_RL, CarCommand.SOURCE_TO

finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(min_value=-1e3, max_value=1e3)
non_finite = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf])


@st.composite
def broken_vector(draw, size: int) -> list[float]:
    """Not ``size`` finite numbers: another length (0 included), or a NaN/inf among them."""
    if draw(st.booleans()):
        length = draw(st.integers(0, 3 * size).filter(lambda n: n != size))
        return draw(st.lists(finite, min_size=length, max_size=length))
    values = draw(st.lists(moderate, min_size=size, max_size=size))
    for index in draw(st.sets(st.integers(0, size - 1), min_size=1)):
        values[index] = draw(non_finite)
    return values


@pytest.fixture(scope='module')
def learner(tmp_path_factory):
    root = tmp_path_factory.mktemp('fuzz_learner')
    policy = write_fresh_policy(root / 'policy.pt', version=INITIAL_VERSION)
    node = NodeProcess('learner', 'learner', [
        '-r', f'__ns:={NAMESPACE}', '-p', f'policy_file:={policy}', '-p', 'training:=true',
        '-p', f'out_dir:={root / "run"}', '-p', f'update_every:={UPDATE_EVERY}', '-p', 'ppo.n_epochs:=2',
        '-p', 'ppo.bc_epochs:=2', '-p', 'ppo.n_minibatches:=2', '-p', 'status_period_s:=0.2'],
        root, env=node_environment()).start()
    probe = Probe('fuzz_learner_probe', NAMESPACE)
    try:
        yield node, probe, probe.client(Act, 'act', timeout=60.0)
    finally:
        probe.close()
        assert node.interrupt() == 0, node.log()[-3000:]


def act(probe, client, observation, deterministic=True) -> Act.Response:
    response = probe.call(client, Act.Request(observation=[float(x) for x in observation],
                                              deterministic=deterministic), timeout=10.0)
    assert response is not None, 'act did not answer within 10 s'
    return response


def assert_acted(response: Act.Response) -> None:
    assert response.success, response.message
    assert len(response.action) == 2 and all(math.isfinite(a) for a in response.action), response.action
    assert abs(response.action[0]) <= 3.0 and abs(response.action[1]) <= 0.7, response.action
    assert math.isfinite(response.log_prob) and math.isfinite(response.value)


def test_malformed_act_requests_are_refused_and_acting_goes_on(learner):
    node, probe, client = learner
    sent = [0]

    @FUZZ
    @given(bad=broken_vector(7), good=st.lists(finite, min_size=7, max_size=7), deterministic=st.booleans())
    def fuzz(bad, good, deterministic):
        sent[0] += 1
        refused = act(probe, client, bad, deterministic)
        assert not refused.success and refused.message and len(refused.action) == 0, refused
        assert ('7 values' in refused.message) if len(bad) != 7 else ('NaN or infinity' in refused.message)
        assert_acted(act(probe, client, good, deterministic))   # huge finite values are normalised and clipped
    fuzz()
    assert sent[0] >= EXAMPLES and node.alive


@st.composite
def malformed_transitions(draw, stream: str) -> Transition:
    message = Transition(stream_id=stream, episode=draw(st.integers(0, 2**32 - 1)),
                         step=draw(st.integers(0, 2**32 - 1)), source=draw(st.sampled_from([RL, TO])),
                         observation=draw(st.lists(moderate, min_size=7, max_size=7)),
                         next_observation=draw(st.lists(moderate, min_size=7, max_size=7)),
                         action=[draw(st.floats(-3.0, 3.0)), draw(st.floats(-0.7, 0.7))],
                         reward=draw(moderate), log_prob=draw(moderate), value=draw(moderate),
                         terminated=draw(st.booleans()), truncated=draw(st.booleans()))
    defect = draw(st.sampled_from(['observation', 'next_observation', 'action', 'reward', 'rl_numbers', 'huge']))
    if defect == 'huge':   # finite, but beyond any real step (MAX_TRANSITION_MAGNITUDE = 1e6)
        where = draw(st.sampled_from(['observation', 'next_observation', 'reward', 'log_prob', 'value']))
        value = draw(st.one_of(st.floats(min_value=1.01e6, max_value=1.7e308), st.floats(min_value=-1.7e308,
                                                                                          max_value=-1.01e6)))
        if where in ('observation', 'next_observation'):
            vector = list(getattr(message, where))
            vector[draw(st.integers(0, 6))] = value
            setattr(message, where, vector)
        else:
            setattr(message, where, value)
            if where in ('log_prob', 'value'):
                message.source = RL      # they are learned from on RL steps only
    elif defect in ('observation', 'next_observation'):
        setattr(message, defect, draw(broken_vector(7)))
    elif defect == 'action':
        message.action = draw(broken_vector(2))
    elif defect == 'reward':
        message.reward = draw(non_finite)
    else:   # an RL step must carry the finite log-prob and value of the policy that sampled it
        message.source = RL
        if draw(st.booleans()):
            message.log_prob = draw(non_finite)
        else:
            message.value = draw(non_finite)
    return message


def valid_transition(stream: str, step: int, rng: np.random.Generator) -> Transition:
    rl = bool(step % 3)
    return Transition(stream_id=stream, episode=1, step=step, source=RL if rl else TO,
                      observation=rng.normal(size=7).tolist(), next_observation=rng.normal(size=7).tolist(),
                      action=[float(rng.uniform(-3, 3)), float(rng.uniform(-0.7, 0.7))],
                      reward=float(rng.normal()), log_prob=float(rng.normal() - 1.0) if rl else math.nan,
                      value=float(rng.normal()) if rl else math.nan, terminated=False, truncated=False,
                      policy_version=INITIAL_VERSION)


def test_malformed_transitions_are_dropped_and_training_goes_on(learner):
    node, probe, client = learner
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    statuses = probe.subscribe(LearnerStatus, 'learner_status', latched)
    diagnostics = probe.subscribe(DiagnosticArray, 'diagnostics', 10)
    # Every message must arrive: reliable, and a history deep enough for the whole burst.
    publisher = probe.node.create_publisher(Transition, 'transition', QoSProfile(
        depth=5000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST))
    assert wait_until(lambda: publisher.get_subscription_count() > 0 and probe.snapshot(statuses), 30.0), node.log()
    before = probe.snapshot(statuses)[-1][1]
    rng = np.random.default_rng(0)
    valid = [0]
    sent = [0]

    @FUZZ
    @given(bad=malformed_transitions('fuzz'), then_valid=st.booleans())
    def fuzz(bad, then_valid):
        publisher.publish(bad)
        sent[0] += 1
        if then_valid:   # a clean stream of consecutive steps, with the malformed ones in between
            publisher.publish(valid_transition('clean', valid[0], rng))
            valid[0] += 1
    fuzz()
    # Enough valid transitions for two updates at least.
    while valid[0] < 2 * UPDATE_EVERY:
        publisher.publish(valid_transition('clean', valid[0], rng))
        valid[0] += 1
    assert publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=30.0))
    assert sent[0] >= EXAMPLES

    def report() -> dict:
        arrays = probe.snapshot(diagnostics)
        return {value.key: value.value for value in arrays[-1][1].status[0].values} if arrays else {}

    def quiet() -> bool:
        # Every valid transition taken in (and no malformed one), no update running and none due. An update
        # takes whatever arrived while the one before ran, so updates are not all UPDATE_EVERY long.
        now = report()
        return bool(now) and int(now['transitions_received']) == before.transitions_received + valid[0] and \
            now['update_running'] == 'False' and \
            int(now['ppo_buffer_size']) + int(now['bc_buffer_size']) < UPDATE_EVERY

    def progress() -> str:
        now = report()
        return (f'received {int(now.get("transitions_received", 0)) - before.transitions_received} of {valid[0]} '
                f'valid; {now.get("updates")} updates, running {now.get("update_running")}, buffers '
                f'{now.get("ppo_buffer_size")} + {now.get("bc_buffer_size")}\n{node.log()[-2000:]}')
    assert wait_until(quiet, 120.0, poll=0.05), progress()
    now = report()
    updates = int(now['updates']) - before.updates
    assert updates >= 1, progress()     # 2 * UPDATE_EVERY valid transitions: at least one full update ran
    assert int(now['policy_version']) == before.policy_version + updates    # one version per update
    assert 'rejected' in node.log(), 'malformed transitions must be logged'
    assert node.alive
    response = act(probe, client, [1.0, 0.2, 0.0, 0.5, 0.0, 0.0, 0.0])
    assert_acted(response)
    assert response.policy_version == int(now['policy_version'])    # acting with the weights trained meanwhile
