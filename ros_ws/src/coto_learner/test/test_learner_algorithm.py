"""PPO learns a task with a known optimum within a small budget; BC drives the mode to its targets."""
import numpy as np
import pytest
import torch

from coto_learner.algorithm import PPOAlgorithm, explained_variance
from coto_learner.buffer import BCDataset, RolloutBuffer
from coto_learner.config import PPOConfig
from coto_learner.policy import BetaPolicy
from coto_learner.toy_env import PointGoalEnv


def evaluate(policy, env, episodes=64, deterministic=True, seed0=10_000):
    total = 0.0
    for k in range(episodes):
        o, _ = env.reset(seed=seed0 + k)
        done = False
        while not done:
            o, r, term, trunc, _ = env.step(policy.act(o, deterministic).action)
            total += r
            done = term or trunc
    return total / episodes


def test_ppo_learns_point_goal():
    """16 updates of 512 steps from 8 environments (one stream each, acted on as a batch)."""
    torch.manual_seed(0)
    envs = [PointGoalEnv() for _ in range(8)]
    cfg = PPOConfig(n_steps=512, n_minibatches=4, n_epochs=10, learning_rate=3e-3, total_steps=16 * 512)
    policy = BetaPolicy(2, envs[0].action_space.low, envs[0].action_space.high)
    algo = PPOAlgorithm(policy, cfg, seed=0)
    before = evaluate(policy, envs[0])
    obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)])
    episode = len(envs)
    for _ in range(16):
        buf = RolloutBuffer()
        for _ in range(cfg.n_steps // len(envs)):
            r = policy.act(obs)
            for i, env in enumerate(envs):
                o2, rew, term, trunc, _ = env.step(r.action[i])
                buf.add(obs[i], r.action[i], r.log_prob[i], r.value[i], rew, o2, term, trunc, stream=i)
                if term or trunc:
                    o2, _ = env.reset(seed=episode)
                    episode += 1
                obs[i] = o2
        stats = algo.update(buf)
        assert np.isfinite([stats[k] for k in ('policy_loss', 'value_loss', 'entropy', 'approx_kl')]).all()
    after = evaluate(policy, envs[0])
    # Optimum 0.5 (E|g|); the initial policy is centred and gets ~0. 0.35 needs a policy that drives to the
    # goal at (nearly) full speed and stops there, which these 8k steps reach with a margin.
    assert before < 0.1
    assert after > 0.35, (before, after)
    assert stats['explained_variance'] > 0.5
    assert algo.env_steps == 16 * 512 and algo.ppo_updates == 16
    assert stats['learning_rate'] == pytest.approx(3e-3 / 16)


def test_first_minibatch_ratio_is_one():
    """Stored log-probs and values come from the very policy being updated (normaliser frozen meanwhile)."""
    torch.manual_seed(1)
    env = PointGoalEnv()
    policy = BetaPolicy(2, env.action_space.low, env.action_space.high)
    policy.obs_rms.update(np.random.default_rng(0).normal(size=(100, 2)))
    cfg = PPOConfig(n_steps=64, n_minibatches=1, n_epochs=1)
    algo = PPOAlgorithm(policy, cfg)
    buf = RolloutBuffer()
    o, _ = env.reset(seed=0)
    for _ in range(64):
        r = policy.act(o)
        o2, rew, term, trunc, _ = env.step(r.action)
        buf.add(o, r.action, r.log_prob, r.value, rew, o2, term, trunc)
        o = o2 if not trunc else env.reset(seed=1)[0]
    stats = algo.update_ppo(buf)  # one minibatch, one epoch: statistics are those before the step
    assert stats['approx_kl'] == pytest.approx(0.0, abs=1e-6)
    assert stats['clip_fraction'] == 0.0


def test_bc_drives_mode_to_targets():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    low, high = np.array([-3.0, -0.7]), np.array([3.0, 0.7])
    policy = BetaPolicy(7, low, high)
    algo = PPOAlgorithm(policy, PPOConfig(bc_learning_rate=3e-3, bc_minibatches=8))
    data = BCDataset()
    w = rng.normal(size=(7, 2))
    obs = rng.normal(size=(256, 7))
    targets_unit = 0.1 + 0.8 / (1 + np.exp(-obs @ w))   # a smooth state-dependent target inside the box
    for o, t in zip(obs, low + targets_unit * (high - low)):
        data.add(o, t)
    first = algo.update_bc(data)
    for _ in range(15):
        stats = algo.update_bc(data)
    assert stats['bc_loss'] < 2e-3 and stats['bc_loss'] < 0.05 * first['bc_loss_before'], (first, stats)
    mode = policy.act(obs, deterministic=True).action
    assert np.abs((mode - low) / (high - low) - targets_unit).max() < 0.15
    # The BC step touches the actor only: the critic is unchanged.
    torch.manual_seed(0)
    fresh = BetaPolicy(7, low, high)
    for p, q in zip(policy.critic.parameters(), fresh.critic.parameters()):
        assert torch.equal(p, q)


def test_explained_variance():
    y = np.array([1.0, 2.0, 3.0])
    assert explained_variance(y, y) == 1.0
    assert explained_variance(np.zeros(3), y) == pytest.approx(1 - np.var(y) / np.var(y))
    assert np.isnan(explained_variance(y, np.ones(3)))
