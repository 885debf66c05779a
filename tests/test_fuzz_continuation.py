"""Malformed input for the `continuation` node's `continuation` service (the horizon comparison's world):
property-based (hypothesis), at least 1000 malformed requests back to back to one long-lived node process, each
followed by a valid request that must still be answered - and answered exactly as the in-process horizon
comparison answers it.

Malformed: the wrong number of candidates, reached flags or sources (0, 1, 3), sources that are not the TO and
the policy once each, NaN or +-inf in the goal, a candidate or an executed command, a negative seed, a
replanning interval of 0, a history as long as the episode, a policy version the node does not hold, and a goal
that is not the episode's.
"""
from __future__ import annotations

import functools
import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from coto_interfaces.msg import CarCommand  # noqa: E402
from coto_interfaces.srv import Continue  # noqa: E402

from graph_harness import REPO, NodeProcess, Probe, node_environment  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

EXAMPLES = 1000
NAMESPACE = f'/fuzz_continuation_{os.getpid()}'
POLICY = REPO / 'results' / 'ppo' / 'policy.pt'
SEED = 1_000_000_000
EPISODE_STEPS = 200
ANSWER_TIMEOUT = 30.0
#: The planner's time budget: a solve over it ends early (and so differs) on a loaded machine; not a speed test.
TIME_BUDGET_S = 10.0
#: The valid requests between malformed ones replan once in their continuation (cheap); the first and the last
#: replan at every step, as the horizon comparison does by default, and are checked against the in-process values.
CHEAP_REPLAN = 19
#: Every this many malformed requests, the valid one after it is continued (the others: both candidates arrived).
CONTINUED_EVERY = 10
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
non_finite = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf])
velocity = st.floats(-3.0, 3.0)
steering = st.floats(-0.7, 0.7)


@functools.cache
def first_goal() -> tuple[float, float]:
    """The first flag of episode SEED (built once, when a test first needs it, not at collection)."""
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    env = CarFlagRunEnv(CarFlagRunConfig())
    try:
        env.reset(seed=SEED)
        return float(env.goal[0]), float(env.goal[1])
    finally:
        env.close()


@functools.cache
def served_version() -> int:
    """The version of the policy file the node serves (read once, when a test first needs it)."""
    from coto_learner.checkpoint import read_archive
    return int(read_archive(POLICY).get('policy_version', 0))


def command(v: float, s: float) -> CarCommand:
    return CarCommand(velocity=float(v), steering_angle=float(s))


def request(candidates=((1.0, 0.0), (2.0, 0.1)), executed=(), reached=(False, False), order=(2, 1), goal=None,
            seed=SEED, replan_steps=1, policy_version=None) -> Continue.Request:
    message = Continue.Request(seed=int(seed), replan_steps=int(replan_steps), reached=list(reached),
                               order=list(order), policy_version=served_version() if policy_version is None else
                               int(policy_version))
    message.candidates = [command(*c) for c in candidates]
    message.executed = [command(*c) for c in executed]
    message.goal.x, message.goal.y = first_goal() if goal is None else goal
    return message


@st.composite
def malformed(draw) -> tuple[Continue.Request, str]:
    """A request with one defect, and a word its refusal must contain."""
    candidates = [(draw(velocity), draw(steering)), (draw(velocity), draw(steering))]
    kind = draw(st.sampled_from(['count', 'order', 'non-finite', 'seed', 'replan', 'history', 'version', 'goal']))
    if kind == 'count':
        field = draw(st.sampled_from(['candidates', 'reached', 'order']))
        n = draw(st.sampled_from([0, 1, 3]))
        values = {'candidates': candidates, 'reached': [False, False], 'order': [2, 1]}
        values[field] = (values[field] * 2)[:n]
        return request(values['candidates'], reached=values['reached'], order=values['order']), '2 candidates'
    if kind == 'order':
        order = draw(st.sampled_from([[1, 1], [2, 2], [0, 1], [2, 3], [4, 2], [255, 1]]))
        return request(candidates, order=order), 'order'
    if kind == 'non-finite':
        where = draw(st.sampled_from(['goal', 'candidate', 'executed']))
        bad = draw(non_finite)
        if where == 'goal':
            return request(candidates, goal=(bad, first_goal()[1]) if draw(st.booleans()) else (first_goal()[0], bad)), 'finite'
        if where == 'candidate':
            candidates[draw(st.integers(0, 1))] = (bad, 0.0) if draw(st.booleans()) else (1.0, bad)
            return request(candidates), 'finite'
        return request(candidates, executed=[(1.0, 0.0)] * draw(st.integers(0, 3)) + [(bad, 0.0)]), 'finite'
    if kind == 'seed':
        return request(candidates, seed=draw(st.integers(-2**63, -1))), 'seed'
    if kind == 'replan':
        return request(candidates, replan_steps=0), 'replan_steps'
    if kind == 'history':
        return request(candidates, executed=[(0.0, 0.0)] * draw(st.sampled_from([EPISODE_STEPS, 1000]))), \
            'executed commands'
    if kind == 'version':
        return request(candidates, policy_version=draw(st.integers(0, 2**32 - 1).filter(lambda v: v != served_version()))), \
            'version'
    offset = draw(st.floats(0.01, 20.0)) * draw(st.sampled_from([-1.0, 1.0]))
    return request(candidates, goal=(first_goal()[0] + offset, first_goal()[1])), 'goal'


@pytest.fixture(scope='module')
def continuation(tmp_path_factory):
    if not POLICY.is_file():
        pytest.skip(f'{POLICY} is not here')
    node = NodeProcess('continuation', 'continuation', ['-r', f'__ns:={NAMESPACE}', '-p', f'policy_file:={POLICY}',
                                                    '-p', f'time_budget_s:={TIME_BUDGET_S}'],
                       tmp_path_factory.mktemp('fuzz_continuation'), env=node_environment()).start()
    probe = Probe('fuzz_continuation_probe', NAMESPACE)
    try:
        yield node, probe, probe.client(Continue, 'continuation', timeout=120.0)
    finally:
        probe.close()
        assert node.interrupt() == 0, node.log()[-3000:]


def call(probe, client, message):
    response = probe.call(client, message, timeout=ANSWER_TIMEOUT)
    assert response is not None, f'continuation did not answer within {ANSWER_TIMEOUT} s'
    return response


def in_process_values(candidates, replan_steps=1) -> list[float]:
    """The in-process horizon comparison's values for the first step of episode SEED (the default planner)."""
    from coto_arbiter.arbitration import Source
    from coto_arbiter.comparisons import ContinuationQuestion
    from coto_arbiter.continuation import ContinuationWorld
    from coto_learner.checkpoint import policy_from_archive, read_archive
    from coto_planner.config import PlannerConfig
    from coto_sim.car_flag_run import CarFlagRunConfig

    world = ContinuationWorld(CarFlagRunConfig(), PlannerConfig(time_budget_s=TIME_BUDGET_S), policy_from_archive(read_archive(POLICY), POLICY),
                              served_version())
    try:
        question = ContinuationQuestion(tuple(candidates), (False, False), (Source.TO, Source.RL), first_goal(), replan_steps,
                                        served_version())
        return list(world.answer(SEED, [], question).values)
    finally:
        world.close()


def test_malformed_continuation_requests_are_refused_and_continuations_go_on(continuation):
    node, probe, client = continuation
    reference = call(probe, client, request())
    assert reference.success, reference.message
    assert reference.values.tolist() == in_process_values(((1.0, 0.0), (2.0, 0.1)))
    assert reference.policy_version == served_version() and len(reference.rl_path_xy) > 0
    cheap = call(probe, client, request(replan_steps=CHEAP_REPLAN))
    assert cheap.values.tolist() == in_process_values(((1.0, 0.0), (2.0, 0.1)), CHEAP_REPLAN)
    arrived = call(probe, client, request(reached=(True, True)))
    assert arrived.success and arrived.values[0] == arrived.values[1] > 0, arrived
    sent = [0]

    @FUZZ
    @given(bad=malformed(), v=velocity, s=steering)
    def fuzz(bad, v, s):
        message, word = bad
        sent[0] += 1
        refused = call(probe, client, message)
        assert not refused.success and word in refused.message, (word, refused.message)
        assert len(refused.message) <= 300 and not len(refused.values)
        if sent[0] % CONTINUED_EVERY:
            # Both candidates reached the flag: answered from the world's state alone (seed, history, goal and
            # version checked), with no continuation to run - cheap.
            answered = call(probe, client, request(((1.0, 0.0), (v, s)), reached=(True, True)))
            assert answered.success, answered.message
            assert answered.values.tolist() == arrived.values.tolist()
        else:
            answered = call(probe, client, request(((1.0, 0.0), (v, s)), replan_steps=CHEAP_REPLAN))
            assert answered.success, answered.message
            assert np.isfinite(answered.values).all() and answered.values[0] == cheap.values[0]
    fuzz()
    assert sent[0] >= EXAMPLES and node.alive
    # After all of that, the same question is answered as before, bit for bit.
    assert call(probe, client, request()).values.tolist() == reference.values.tolist()
