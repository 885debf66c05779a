"""The look-ahead comparison on CarFlagRun: the one-step veto of a manoeuvre that pays later, and its fix.

Seed 1000000001 is the episode results/beyond-the-paper.md traces: the flag abeam inside the turning circle,
the TO's plan reverses at full lock (first *increasing* the distance), and a policy that proposes standing
still wins every one-step comparison and parks the car next to the flag. The TO's numbers are PyBullet's and
CasADi's, bit-identical across x86-64 CPUs (results/README.md, "Reproducibility").
"""
from pathlib import Path

import numpy as np
import pytest

from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.coto_env import make_coto_carflagrun
from coto_arbiter.in_process import CoTOController
from coto_learner.checkpoint import load_policy
from coto_planner.config import PlannerConfig
from coto_planner.evaluation import in_process_planner_config, load_preset
from coto_planner.to_controller import TOController
from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
from coto_sim.rollout import run_episodes

SEED = 1_000_000_001


#: The untrained policy of the screening runs (seed 0): its mode is close to standing still.
UNTRAINED = Path(__file__).resolve().parents[4] / 'results/screen/paper-cfbc-s0/snapshots/policy-00000000.pt'


def progress_planner():
    return PlannerConfig.from_dict(load_preset('progress')).replace(time_budget_s=in_process_planner_config().time_budget_s)


@pytest.fixture(scope='module')
def env():
    env = CarFlagRunEnv(CarFlagRunConfig())
    yield env
    env.close()


def _return(env, controller):
    return run_episodes(env, controller, [SEED], progress=False)[0]


def test_the_one_step_comparison_parks_the_car_and_the_lookahead_lets_the_to_manoeuvre(env):
    policy, _ = load_policy(UNTRAINED)
    to_alone = _return(env, TOController(progress_planner())).episode_return
    # With a 5 mm margin the policy wins only the steps where the TO's reversal gives up more than that.
    one_step = _return(env, CoTOController(TOController(progress_planner()), policy,
                                           ArbitrationConfig(rl_margin=0.005), deterministic=True)).episode_return
    lookahead = _return(env, CoTOController(TOController(progress_planner()), policy,
                                            ArbitrationConfig(comparison='lookahead'), deterministic=True))
    assert to_alone > 15.0
    assert one_step < to_alone - 10.0, (one_step, to_alone)                       # the veto
    assert lookahead.episode_return >= to_alone - 0.5, (lookahead.episode_return, to_alone)
    assert lookahead.info['policy_share'] < 0.05


def test_coto_env_reports_both_values_and_stays_a_function_of_seed_and_actions():
    def episode():
        env = make_coto_carflagrun(planner=progress_planner().to_dict(), comparison='lookahead')
        try:
            env.reset(seed=SEED)
            rng = np.random.default_rng(0)
            rewards, infos = [], []
            for _ in range(40):
                action = rng.uniform([-3.0, -0.7], [3.0, 0.7])
                _, reward, _, _, info = env.step(action)
                rewards.append(reward)
                infos.append(info['arbitration'])
            return rewards, infos
        finally:
            env.close()

    rewards, infos = episode()
    assert rewards == episode()[0]                                                  # replayable (resume)
    assert all(np.isfinite(i['to_value']) and np.isfinite(i['rl_value']) for i in infos)
    for i in infos:
        assert i['chose_policy'] == (i['rl_reward'] + i['rl_value'] > i['to_reward'] + i['to_value'])
    assert 0 < sum(i['chose_policy'] for i in infos) < len(infos)                   # both sides win sometimes


def test_an_unknown_comparison_is_a_one_line_error():
    with pytest.raises(ValueError, match="ArbitrationConfig.comparison must be one of one-step, lookahead, horizon, "
                                         "got 'two-step'"):
        make_coto_carflagrun(comparison='two-step')


def test_the_horizon_comparison_is_refused_where_there_is_no_policy():
    with pytest.raises(ValueError, match="'horizon' continues the policy's candidate.*use 'one-step' or 'lookahead'"):
        make_coto_carflagrun(comparison='horizon')
    controller = CoTOController(TOController(progress_planner()), None, ArbitrationConfig(mode='to',
                                                                                         comparison='horizon'))
    assert controller.arbitration.comparison == 'horizon' and controller.mode.label == 'to'


@pytest.mark.slow  # an evaluation under the horizon comparison
def test_the_horizon_comparison_lets_the_to_manoeuvre_and_values_each_candidate_by_its_own_continuation(env):
    """Section 3's collapse under the horizon comparison: each candidate continued in the car by its own
    controller (the TO replanning) for the rest of the TO's horizon. The TO's reversal pays within that
    horizon, standing still does not, so the TO wins where the one-step comparison parked the car."""
    policy, _ = load_policy(UNTRAINED)
    to_alone = _return(env, TOController(progress_planner())).episode_return
    controller = CoTOController(TOController(progress_planner()), policy, ArbitrationConfig(comparison='horizon'),
                                deterministic=True)
    horizon = _return(env, controller)
    assert horizon.episode_return >= to_alone - 0.5, (horizon.episode_return, to_alone)
    verdict = controller.last_step.verdict
    assert np.isfinite(verdict.to_value) and np.isfinite(verdict.rl_value)
    # Each value is a 19-step continuation in the car: it cannot promise more than the top speed over that time.
    assert verdict.rl_value <= 3.0 * 19 * 0.05 + 1e-9 and verdict.to_value <= 3.0 * 19 * 0.05 + 1e-9


def test_the_horizon_comparisons_continuations_leave_the_real_episode_and_the_tos_warm_start_as_they_were(env):
    from coto_arbiter.arbitration import Source, simulation_order
    from coto_arbiter.comparisons import Horizon
    from coto_arbiter.in_process import horizon_values, simulate_pair_outcomes

    policy, _ = load_policy(UNTRAINED)
    planner = TOController(progress_planner())
    observation, _ = env.reset(seed=SEED)
    planner.reset(env)
    for _ in range(5):
        observation, *_ = env.step(planner.act(env, observation)[0])
    to_action, _ = planner.act(env, observation)
    rl_action = policy.mode_actions(observation)[0]
    before_state, before_memory = env.car_state(), planner.optimizer.warm_start_memory()
    outcomes = simulate_pair_outcomes(env, to_action, rl_action, Source.TO)
    question = Horizon().question([to_action, rl_action], outcomes, simulation_order(Source.TO), env.goal)
    values = horizon_values(env, planner, policy, question)
    assert all(np.isfinite(values)) and values[0] != values[1]
    assert env.car_state() == before_state
    after_memory = planner.optimizer.warm_start_memory()
    assert len(after_memory) == len(before_memory) and all(a is b for a, b in zip(before_memory, after_memory))


def test_the_horizon_comparison_needs_the_policy():
    with pytest.raises(ValueError, match="'horizon' needs the policy"):
        from coto_arbiter.arbitration import Candidate, Source
        from coto_arbiter.in_process import arbitrate
        environment = CarFlagRunEnv()
        try:
            environment.reset(seed=SEED)
            planner = TOController(progress_planner())
            planner.reset(environment)
            to_action, _ = planner.act(environment, None)
            arbitrate(environment, ArbitrationConfig(comparison='horizon'), Candidate(to_action, Source.TO),
                      Candidate(np.zeros(2), Source.RL), planner=planner, policy=None)
        finally:
            environment.close()


def test_mode_actions_are_the_deterministic_acts_bit_for_bit():
    import torch

    from coto_arbiter.in_process import mode_actions

    from coto_learner.policy import BetaPolicy

    torch.manual_seed(0)
    policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
    observations = np.random.default_rng(1).normal(size=(5, 7))
    np.testing.assert_array_equal(policy.mode_actions(observations),
                                  policy.act(observations, deterministic=True).action)
    np.testing.assert_array_equal(mode_actions(policy, observations), policy.mode_actions(observations))
