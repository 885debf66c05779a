"""The winning comparisons in the graph, lock-step: the look-ahead (plans from the candidates' end states, the
planner's ``plan_values``) and the horizon (each candidate continued in an exact world of its own, the continuation
node). For each, one module-scoped graph - sim, planner, learner, arbiter (and the continuation node) as `ros2 run`
processes - drives three short evaluation episodes with the shipped pure-PPO policy and the `progress` TO, and the
tests check against the in-process code of ``coto evaluate --comparison ...`` on the same seeds:

* every decision is the in-process one, bit for bit: both candidates, both one-step rewards, both compared values,
  the winner; and every episode's return;
* no step was degraded (generous deadlines: timing is not under test here, bench/coto.py measures it);
* horizon: the decision records name the policy version each continuation drove with and carry both continued
  paths;
* look-ahead: the transitions the learner receives carry what the in-process trainer's environment reports
  (each candidate's action, reward and simulated next observation), and the learner, given them, builds exactly the
  PPO samples and cloning pairs the in-process trainer builds with the shipped learner options.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from test_graph_support import EVALUATION_SEED, NodeProcess, Probe, stop_all

from coto_interfaces.msg import Decision, EpisodeSummary, Transition  # noqa: E402

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / 'results' / 'ppo' / 'policy.pt'
EPISODES = 3
STEPS = 40
RUN_TIMEOUT = 600.0
#: The shipped learner options (studies/coto-horizon.yaml's ppo block).
SHIPPED_LEARNER = {'advantage_baseline': 'to', 'minibatch_size': 64, 'advantage_centering': False,
                   'bc_decay': 'policy_share', 'bc_min_gap_m': 0.002}


def planner_parameters() -> dict:
    from coto_planner.evaluation import load_preset

    return {**load_preset('progress'), 'time_budget_s': 10.0}


@pytest.fixture(scope='module', params=['lookahead', 'horizon'])
def run(request, tmp_path_factory):
    comparison = request.param
    out = tmp_path_factory.mktemp(f'graph_{comparison}')
    ns = f'/cmp_{comparison}'
    probe = Probe(f'{comparison}_probe')
    processes: list[NodeProcess] = []
    try:
        env = {'env.episode_steps': STEPS}
        planner = planner_parameters()
        processes.append(NodeProcess('sim', 'coto_sim', 'sim', out, namespace=ns, parameters=env))
        processes.append(NodeProcess('planner', 'coto_planner', 'planner', out, namespace=ns, parameters=planner))
        if comparison == 'horizon':
            processes.append(NodeProcess('continuation', 'coto_arbiter', 'continuation', out, namespace=ns,
                                         parameters={**planner, **env, 'policy_file': str(POLICY)}))
        processes.append(NodeProcess('learner', 'coto_learner', 'learner', out, namespace=ns,
                                     parameters={'policy_file': str(POLICY)}))
        topics = {name: probe.subscribe(kind, f'{ns}/{name}')
                  for name, kind in (('decision', Decision), ('transition', Transition),
                                     ('episode_summary', EpisodeSummary))}
        arbiter = NodeProcess('arbiter', 'coto_arbiter', 'arbiter', out, namespace=ns, parameters={
            'episodes': EPISODES, 'first_seed': EVALUATION_SEED, 'deterministic': True, 'mode': 'coto',
            'comparison': comparison, 'planner_timeout_s': 5.0, 'learner_timeout_s': 5.0,
            'simulate_timeout_s': 5.0, 'comparison_timeout_s': 10.0, 'step_timeout_s': 10.0,
            'startup_timeout_s': 300.0})
        processes.append(arbiter)
        summaries = topics['episode_summary']
        probe.wait_until(lambda: len(summaries) >= EPISODES or not arbiter.alive, RUN_TIMEOUT, processes[:-1])
        assert arbiter.wait(30.0) == 0, arbiter.log()[-4000:]
        assert probe.wait_until(lambda: len(topics['decision']) >= EPISODES * STEPS
                                and len(topics['transition']) >= EPISODES * STEPS, 30.0), probe.counts()
        stop_all(processes[:-1])
        yield {'comparison': comparison, 'decisions': list(topics['decision'].messages),
               'transitions': list(topics['transition'].messages),
               'summaries': list(summaries.messages), 'arbiter_log': arbiter.log()}
    finally:
        for process in processes:
            process.kill()
        probe.close()


def in_process_controller(comparison: str):
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.in_process import CoTOController
    from coto_learner.checkpoint import load_policy
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController

    policy, _ = load_policy(POLICY)
    return CoTOController(TOController(PlannerConfig.from_dict(planner_parameters())), policy,
                          ArbitrationConfig(comparison=comparison), deterministic=True)


def test_every_decision_and_every_return_is_the_in_process_ones_bit_for_bit(run):
    from coto_sim.car_flag_run import CarFlagRunEnv

    decisions = sorted(run['decisions'], key=lambda d: (d.episode, d.step))
    episodes = sorted({d.episode for d in decisions})
    assert len(episodes) == EPISODES and len(decisions) == EPISODES * STEPS
    summaries = {s.episode: s for s in run['summaries']}
    controller = in_process_controller(run['comparison'])
    env = CarFlagRunEnv(episode_steps=STEPS)
    try:
        for index, episode in enumerate(episodes):
            observation, _ = env.reset(seed=EVALUATION_SEED + index)
            controller.reset(env)
            episode_return = 0.0
            for d in (d for d in decisions if d.episode == episode):
                where = f'{run["comparison"]}: episode {episode} step {d.step}'
                step = controller.decide(env, observation)
                verdict = step.verdict
                assert d.degraded_flags == 0 and d.degraded_reason == '', (where, d.degraded_reason)
                assert d.comparison == run['comparison'], where
                assert (d.to_command.velocity, d.to_command.steering_angle) == tuple(step.to.action), where
                assert (d.rl_command.velocity, d.rl_command.steering_angle) == tuple(step.rl.action), where
                assert (d.to_reward, d.rl_reward) == (verdict.to_reward, verdict.rl_reward), where
                assert (d.to_ahead_value, d.rl_ahead_value) == (verdict.to_value, verdict.rl_value), where
                assert d.winner == int(verdict.winner), where
                observation, reward, _, truncated, _ = env.step(verdict.action)
                episode_return += reward
            assert truncated
            assert summaries[episode].episode_return == episode_return, run['comparison']
    finally:
        env.close()
    assert all(math.isfinite(d.to_ahead_value) and math.isfinite(d.rl_ahead_value) for d in decisions)


def test_horizon_records_name_the_policy_version_and_carry_both_continued_paths(run):
    if run['comparison'] != 'horizon':
        pytest.skip('the horizon comparison only')
    for d in run['decisions']:
        assert d.continuation_policy_version == d.policy_version > 0   # the version that proposed the candidate
        # 19 continued steps after the candidate's own: 20 positions; none for a candidate that reached the flag.
        assert len(d.to_continuation_xy) in (0, 2 * 20) and len(d.rl_continuation_xy) in (0, 2 * 20)
    assert sum(len(d.to_continuation_xy) == len(d.rl_continuation_xy) == 40 for d in run['decisions']) \
        >= 0.9 * len(run['decisions'])
    for d in run['decisions']:
        assert math.isfinite(d.comparison_latency) and d.comparison_latency > 0.0


def test_lookahead_transitions_build_the_in_process_trainers_samples_and_cloning_pairs(run):
    """With a frozen policy, the learner, fed the graph's transitions, builds the PPO buffer and the BC dataset the
    in-process trainer builds from its arbitrated environment's steps (the same actions, on the same seeds)."""
    if run['comparison'] != 'lookahead':
        pytest.skip('the look-ahead comparison only')
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.coto_env import CoTOEnv
    from coto_learner.buffer import BCDataset, RolloutBuffer, route_step
    from coto_learner.checkpoint import load_policy
    from coto_learner.config import PPOConfig
    from coto_learner.online import Compared, OnlineLearner
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunEnv

    config = PPOConfig(**SHIPPED_LEARNER)
    policy, _ = load_policy(POLICY)
    transitions = sorted(run['transitions'], key=lambda t: (t.episode, t.step))
    learner = OnlineLearner(policy, config, training=True, update_every=10 ** 6)
    for t in transitions:
        learner.add_transition(
            'g', t.source == 1, list(t.observation), list(t.action), t.reward, list(t.next_observation),
            t.terminated, t.truncated, t.log_prob, t.value, episode=t.episode, step=t.step,
            policy_version=t.policy_version,
            compared=Compared(list(t.to_action), t.to_reward, list(t.to_next_observation), list(t.rl_action),
                              t.rl_reward, list(t.rl_next_observation), t.rl_log_prob, t.rl_value))
    # In process: the trainer's arbitrated environment stepped with the policy's (deterministic) proposals.
    buffer, dataset = RolloutBuffer(), BCDataset()
    env = CoTOEnv(CarFlagRunEnv(episode_steps=STEPS), TOController(PlannerConfig.from_dict(planner_parameters())),
                  ArbitrationConfig(comparison='lookahead'))
    try:
        for index, episode in enumerate(sorted({t.episode for t in transitions})):
            observation, _ = env.reset(seed=EVALUATION_SEED + index)
            for t in (t for t in transitions if t.episode == episode):
                result = policy.act(observation, deterministic=True)
                assert tuple(t.rl_action) == tuple(np.asarray(result.action, dtype=float)), t.step
                next_observation, reward, terminated, truncated, info = env.step(result.action)
                arbitration = info['arbitration']
                where = f'episode {episode} step {t.step}'
                assert tuple(t.to_action) == tuple(arbitration['other_action']), where
                assert (t.to_reward, t.rl_reward) == (arbitration['to_reward'], arbitration['rl_reward']), where
                assert tuple(t.to_next_observation) == tuple(arbitration['to_next_obs']), where
                assert tuple(t.rl_next_observation) == tuple(arbitration['rl_next_obs']), where
                assert t.reward == reward and tuple(t.next_observation) == tuple(next_observation), where
                route_step(buffer, dataset, 'g', arbitration['chose_policy'], observation, result.action, reward,
                           next_observation, terminated, truncated, log_prob=float(result.log_prob),
                           value=float(result.value), to_action=arbitration['other_action'],
                           to_reward=arbitration['to_reward'], rl_reward=arbitration['rl_reward'],
                           to_next_obs=arbitration['to_next_obs'], rl_next_obs=arbitration['rl_next_obs'],
                           bc_min_gap_m=config.bc_min_gap_m, ppo_samples=config.ppo_samples,
                           bc_pairs=config.bc_pairs)
                observation = next_observation
    finally:
        env.close()
    graph_batch, batch = learner._buffer.as_batch(), buffer.as_batch()
    assert len(batch) > 0 and len(dataset) > 0          # both kinds of step happened
    for name in ('obs', 'actions', 'log_probs', 'values', 'rewards', 'next_obs', 'ends', 'terminated',
                 'baseline_rewards', 'baseline_next_obs'):
        np.testing.assert_array_equal(getattr(graph_batch, name), getattr(batch, name), err_msg=name)
    np.testing.assert_array_equal(learner._dataset.obs, dataset.obs)
    np.testing.assert_array_equal(learner._dataset.actions, dataset.actions)
