"""The horizon comparison's continuation node dies and comes back while a lock-step graph drives: the steps in
between are decided on one step, each flagged DEGRADED_CONTINUATION_UNAVAILABLE with its reason, none waits for
the dead node past ``comparison_timeout_s``; the node started again catches up with the running episode (it
replays it from its seed) and the horizon decisions resume, each naming the policy version that drove its
continuation.
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip('rclpy')
from test_graph_support import EVALUATION_SEED, NodeProcess, Probe, stop_all  # noqa: E402

from coto_interfaces.msg import Decision, EpisodeSummary  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / 'results' / 'ppo' / 'policy.pt'
NS = '/faults_continuation'
STEPS = 60                          # per episode
EPISODES = 6
COMPARISON_TIMEOUT = 2.0            # the arbiter's deadline for the continuation's answer [s]
RUN_TIMEOUT = 600.0


def planner_parameters() -> dict:
    from coto_planner.evaluation import load_preset

    return {**load_preset('progress'), 'time_budget_s': 10.0}


def test_a_dead_continuation_node_degrades_its_steps_to_one_step_and_a_restarted_one_catches_up(tmp_path):
    out = tmp_path
    probe = Probe('faults_continuation_probe')
    env = {'env.episode_steps': STEPS}
    planner = planner_parameters()
    continuation_parameters = {**planner, **env, 'policy_file': str(POLICY)}
    processes = [NodeProcess('sim', 'coto_sim', 'sim', out, namespace=NS, parameters=env),
                 NodeProcess('planner', 'coto_planner', 'planner', out, namespace=NS, parameters=planner),
                 NodeProcess('learner', 'coto_learner', 'learner', out, namespace=NS,
                             parameters={'policy_file': str(POLICY)})]
    continuation = NodeProcess('continuation', 'coto_arbiter', 'continuation', out, namespace=NS,
                               parameters=continuation_parameters)
    decisions = probe.subscribe(Decision, f'{NS}/decision')
    summaries = probe.subscribe(EpisodeSummary, f'{NS}/episode_summary')
    arbiter = None
    try:
        arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', out, namespace=NS, parameters={
            'episodes': EPISODES, 'first_seed': EVALUATION_SEED, 'deterministic': True, 'mode': 'coto',
            'comparison': 'horizon', 'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0, 'simulate_timeout_s': 5.0,
            'comparison_timeout_s': COMPARISON_TIMEOUT, 'step_timeout_s': 10.0, 'startup_timeout_s': 300.0})
        # Healthy first: horizon decisions with both continuations.
        assert probe.wait_until(lambda: len(decisions) >= 20 or not arbiter.alive, RUN_TIMEOUT,
                                [*processes, continuation]), probe.counts()
        continuation.kill()
        killed_at = len(decisions)
        assert probe.wait_until(lambda: len(decisions) >= killed_at + 15 or not arbiter.alive, RUN_TIMEOUT,
                                processes), probe.counts()
        continuation.start()
        restarted_at = len(decisions)
        assert probe.wait_until(lambda: len(summaries) >= EPISODES or not arbiter.alive, RUN_TIMEOUT,
                                [*processes, continuation]), probe.counts()
        assert arbiter.wait(30.0) == 0, arbiter.log_tail()
    finally:
        stop_all([p for p in (*processes, continuation) if p.alive])
        probe.close()

    records = list(decisions.messages)
    assert len(records) == EPISODES * STEPS
    flag = Decision.DEGRADED_CONTINUATION_UNAVAILABLE
    healthy = records[:killed_at - 3]                 # the steps decided before the kill
    assert all(d.degraded_flags == 0 and len(d.rl_continuation_xy) in (0, 40) for d in healthy), \
        [d.degraded_reason for d in healthy if d.degraded_flags]
    outage = records[killed_at + 3:restarted_at]      # a few steps of margin on either side of the kill
    assert outage and all(d.degraded_flags & flag and 'continuation' in d.degraded_reason for d in outage), \
        [(d.degraded_flags, d.degraded_reason) for d in outage[:3]]
    for d in outage:                                  # decided on one step, without waiting past the deadline
        assert math.isnan(d.to_ahead_value) and math.isnan(d.rl_ahead_value), d
        assert d.winner in (1, 2) and not len(d.to_continuation_xy) and not len(d.rl_continuation_xy)
        assert not math.isfinite(d.comparison_latency) or d.comparison_latency <= COMPARISON_TIMEOUT + 0.5, d
    # Back: the restarted node replays the running episode from its seed and answers again.
    resumed = [d for d in records[restarted_at:] if d.degraded_flags == 0]
    assert len(resumed) >= 10, f'{len(resumed)} horizon decisions after the restart'
    assert all(d.continuation_policy_version == d.policy_version > 0 for d in resumed)
    assert sum(len(d.to_continuation_xy) == 40 for d in resumed) >= 0.8 * len(resumed)
