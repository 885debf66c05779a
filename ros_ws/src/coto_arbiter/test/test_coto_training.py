"""CoTO-PPO training (Algorithm 1) through coto_learner's loop: the D_PPO / D_SL split, logs, exact resume."""
import gymnasium
import numpy as np
import pytest
import torch

from coto_learner.checkpoint import read_archive
from coto_learner.config import PPOConfig
from coto_learner.envs import EnvRunner
from coto_learner.policy import BetaPolicy
from coto_learner.toy_env import PointGoalEnv
from coto_learner.train_ppo import collect_rollout, train
from coto_learner.training_log import TIMING_COLUMNS, read_csv

from coto_arbiter.coto_env import make_coto_carflagrun

SMALL = PPOConfig(n_steps=64, n_minibatches=4, n_epochs=3)


class TakeoverEveryThirdStep(gymnasium.Wrapper):
    """A toy arbitrated env: every third step "the TO" executes 0 instead of the policy's action."""

    def __init__(self, env):
        super().__init__(env)
        self.count = 0

    def step(self, action):
        self.count += 1
        taken_over = self.count % 3 == 0
        other = np.zeros_like(np.asarray(action, dtype=np.float64))
        observation, reward, terminated, truncated, info = self.env.step(other if taken_over else action)
        info = dict(info, arbitration={'chose_policy': not taken_over, 'other_action': other})
        return observation, reward, terminated, truncated, info


def toy_arbitrated_env(**kwargs):
    return TakeoverEveryThirdStep(PointGoalEnv(**kwargs))


def toy_seed(train_seed, k):
    return 1000 * train_seed + k


def test_taken_over_steps_become_bc_pairs_and_cut_the_ppo_stretches(tmp_path):
    train(SMALL, tmp_path / 'run', steps=2 * 64, seed=0, env_factory=toy_arbitrated_env, seed_fn=toy_seed,
          progress=False, tensorboard=False, plot=False, algo_name='coto-ppo')
    rows = read_csv(tmp_path / 'run' / 'progress.csv')
    assert len(rows) == 2
    for row in rows:
        ppo, bc = int(row['ppo_samples']), int(row['bc_samples'])
        assert ppo + bc == 64
        assert bc in (21, 22)  # every third of 64 steps
        assert float(row['policy_share']) == pytest.approx(ppo / 64)
        assert np.isfinite(float(row['bc_loss']))
    assert read_archive(tmp_path / 'run' / 'policy.pt')['metadata']['algo'] == 'coto-ppo'


@pytest.mark.parametrize('factory', [toy_arbitrated_env, PointGoalEnv])
def test_collect_rollout_counts_what_it_routed(factory):
    runner = EnvRunner(factory, {}, 1, lambda k: toy_seed(0, k))
    try:
        runner.start()
        torch.manual_seed(0)
        policy = BetaPolicy(2, runner.action_space.low, runner.action_space.high)
        rollout = collect_rollout(runner, policy, SMALL)
    finally:
        runner.close()
    if factory is PointGoalEnv:   # nothing arbitrates: every step is the policy's, and no share is claimed
        assert (rollout.arbitrated_steps, len(rollout.buffer), len(rollout.bc_pairs)) == (0, 64, 0)
        assert np.isnan(rollout.policy_share)
    else:
        assert rollout.arbitrated_steps == 64
        assert rollout.policy_steps == len(rollout.buffer) == 64 - len(rollout.bc_pairs) == 64 - 21
        assert rollout.policy_share == pytest.approx(43 / 64)
    assert rollout.observations is None and rollout.stacked_observations() is None   # ppo_samples 'winners'


def algorithmic(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.mark.slow
def test_coto_training_on_carflagrun_resumes_to_the_same_numbers(tmp_path):
    # Short episodes so that both the cut and the resume fall inside episodes and across their ends.
    kw = dict(steps=3 * 64, seed=1, env_factory=make_coto_carflagrun, env_kwargs={'episode_steps': 50},
              progress=False, tensorboard=False, plot=False, algo_name='coto-ppo')
    train(SMALL, tmp_path / 'full', **kw)
    train(SMALL, tmp_path / 'cut', stop_after_updates=1, **kw)
    train(SMALL, tmp_path / 'cut', resume=True, **kw)
    full, cut = read_csv(tmp_path / 'full' / 'progress.csv'), read_csv(tmp_path / 'cut' / 'progress.csv')
    assert len(full) == 3
    assert algorithmic(full) == algorithmic(cut)
    shares = [float(r['policy_share']) for r in full]
    assert all(0.0 < s < 1.0 for s in shares)  # both sides win some steps
    a, b = read_archive(tmp_path / 'full' / 'checkpoint.pt'), read_archive(tmp_path / 'cut' / 'checkpoint.pt')
    for key, value in a['policy_state'].items():
        assert torch.equal(value, b['policy_state'][key]), key


def test_preparing_the_solve_ahead_changes_nothing():
    rng = np.random.default_rng(0)
    actions = rng.uniform([-3.0, -0.7], [3.0, 0.7], size=(40, 2))
    runs = []
    for prepare in (False, True):
        env = make_coto_carflagrun(episode_steps=40)
        observation, _ = env.reset(seed=7)
        trace = [observation]
        for action in actions:
            if prepare:
                env.prepare_next_step()
            observation, reward, _, _, info = env.step(action)
            trace.append(np.concatenate([observation, [reward, info['arbitration']['chose_policy']]]))
        env.close()
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_arbitrated_env_reports_the_tos_counterfactual_outcome():
    """info['arbitration'] carries r_TO and s'_TO from the shadow simulation: when the TO's candidate is the one
    executed, they are exactly the step's reward and next observation (the TO-baselined advantage uses them)."""
    env = make_coto_carflagrun(episode_steps=30)
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    seen_to_win = False
    for _ in range(30):
        observation, reward, _, _, info = env.step(rng.uniform([-3.0, -0.7], [3.0, 0.7]))
        arbitration = info['arbitration']
        assert arbitration['to_next_obs'].shape == observation.shape
        if not arbitration['chose_policy']:
            seen_to_win = True
            assert arbitration['to_reward'] == reward
            np.testing.assert_array_equal(arbitration['to_next_obs'], observation)
        else:
            assert arbitration['rl_reward'] == reward and arbitration['to_reward'] <= reward
            # ... and when the policy's is, its shadow next observation is the step's (ppo_samples 'all').
            np.testing.assert_array_equal(arbitration['rl_next_obs'], observation)
    env.close()
    assert seen_to_win


def test_coto_training_with_the_learner_options_runs_and_logs(tmp_path):
    options = SMALL.replace(advantage_baseline='to', minibatch_size=16, advantage_centering=False,
                            bc_decay='policy_share', bc_min_gap_m=0.002)
    train(options, tmp_path / 'run', steps=64, seed=0, env_factory=make_coto_carflagrun,
          env_kwargs={'episode_steps': 32}, progress=False, tensorboard=False, plot=False, algo_name='coto-ppo')
    row = read_csv(tmp_path / 'run' / 'progress.csv')[0]
    assert np.isfinite(float(row['approx_kl'])) and int(row['ppo_samples']) > 0
    assert int(row['ppo_samples']) + int(row['bc_samples']) <= 64   # ties and near-ties are not cloned


def test_coto_training_with_every_proposal_a_ppo_sample(tmp_path):
    """ppo_samples 'all': every one of the rollout's 64 steps is a PPO sample, won or lost, and it resumes."""
    options = SMALL.replace(advantage_baseline='to', ppo_samples='all', bc_min_gap_m=0.002)
    kwargs = dict(env_factory=make_coto_carflagrun, env_kwargs={'episode_steps': 32}, progress=False,
                  tensorboard=False, plot=False, algo_name='coto-ppo')
    train(options, tmp_path / 'run', steps=128, seed=0, stop_after_updates=1, **kwargs)
    train(options, tmp_path / 'run', steps=128, seed=0, resume=True, **kwargs)
    train(options, tmp_path / 'whole', steps=128, seed=0, **kwargs)
    rows = read_csv(tmp_path / 'run' / 'progress.csv')
    assert [int(row['ppo_samples']) for row in rows] == [64, 64]
    assert float(rows[0]['policy_share']) < 1.0          # some proposals lost, and were trained on anyway
    assert algorithmic(rows) == algorithmic(read_csv(tmp_path / 'whole' / 'progress.csv'))


def test_a_stochastic_coto_evaluation_is_reproducible_and_leaves_the_global_rng_alone():
    """CoTOController samples from its own seeded stream: the same seed gives the same episode, whatever
    the global torch generator holds (it is seeded at random in every process)."""
    from coto_arbiter.in_process import CoTOController
    from coto_learner.policy import BetaPolicy
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    env = CarFlagRunEnv(CarFlagRunConfig(episode_steps=20))
    policy = BetaPolicy(7, env.action_space.low, env.action_space.high)
    returns = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)
        before = torch.get_rng_state()
        controller = CoTOController(TOController(PlannerConfig(time_budget_s=10.0)), policy,
                                    deterministic=False, seed=5)
        returns.append([r.episode_return for r in run_episodes(env, controller, [11, 12])])
        assert torch.equal(torch.get_rng_state(), before)
    env.close()
    assert returns[0] == returns[1]
