"""GAE over stretches cut by another controller, against a hand-computed example; buffer semantics."""
import numpy as np
import pytest
import torch

from coto_learner.algorithm import PPOAlgorithm
from coto_learner.buffer import BCDataset, RolloutBuffer, compute_gae
from coto_learner.config import PPOConfig
from coto_learner.policy import BetaPolicy


def obs(k):
    return np.full(3, float(k))


def test_gae_with_a_cut_and_a_termination_matches_hand_computation():
    # One stream, steps t=0..4 of an episode; t=2 was chosen by the TO (not in the buffer).
    # gamma = lambda = 0.5 -> gamma*lambda = 0.25.
    #   t=3 (idx 3) terminated:    delta = 4 + 0       - 1.0 = 3.0    A = 3.0
    #   t=2 (idx 2) -> idx 3:      delta = 3 + 0.5*1.0 - 2.0 = 1.5    A = 1.5 + 0.25*3.0 = 2.25
    #   t=1 (idx 1) cut, V' = 4:   delta = 2 + 0.5*4.0 - 1.0 = 3.0    A = 3.0 (recursion cut)
    #   t=0 (idx 0) -> idx 1:      delta = 1 + 0.5*1.0 - 0.5 = 1.0    A = 1.0 + 0.25*3.0 = 1.75
    buf = RolloutBuffer()
    buf.add(obs(0), [0.0], -1.0, 0.5, 1.0, obs(1))
    buf.add(obs(1), [0.0], -1.0, 1.0, 2.0, obs(2))
    buf.cut()                                   # step t=2 is the TO's
    buf.add(obs(3), [0.0], -1.0, 2.0, 3.0, obs(4))
    buf.add(obs(4), [0.0], -1.0, 1.0, 4.0, obs(5), terminated=True)
    batch = buf.as_batch()
    np.testing.assert_array_equal(batch.ends, [False, True, False, True])
    end_values = np.array([np.nan, 4.0, np.nan, 123.0])  # used only at ends; 123 is masked by termination
    adv, ret = compute_gae(batch.rewards, batch.values, batch.ends, batch.terminated, end_values, 0.5, 0.5)
    np.testing.assert_allclose(adv, [1.75, 3.0, 2.25, 3.0])
    np.testing.assert_allclose(ret, [2.25, 4.0, 4.25, 4.0])


def test_truncation_bootstraps_and_rollout_end_bootstraps():
    buf = RolloutBuffer()
    buf.add(obs(0), [0.0], 0.0, 0.0, 1.0, obs(1), truncated=True)   # time limit: bootstrapped, not zero
    buf.add(obs(10), [0.0], 0.0, 0.0, 1.0, obs(11))                 # new episode; rollout ends here
    b = buf.as_batch()
    np.testing.assert_array_equal(b.ends, [True, True])
    np.testing.assert_array_equal(b.terminated, [False, False])
    adv, _ = compute_gae(b.rewards, b.values, b.ends, b.terminated, np.array([2.0, 3.0]), 0.9, 0.95)
    np.testing.assert_allclose(adv, [1.0 + 0.9 * 2.0, 1.0 + 0.9 * 3.0])


def test_observation_mismatch_cuts_even_without_explicit_cut():
    buf = RolloutBuffer()
    buf.add(obs(0), [0.0], 0.0, 0.0, 0.0, obs(1))
    buf.add(obs(2), [0.0], 0.0, 0.0, 0.0, obs(3))   # obs(2) != next_obs obs(1): a step in between was not ours
    buf.add(obs(3), [0.0], 0.0, 0.0, 0.0, obs(4))
    np.testing.assert_array_equal(buf.as_batch().ends, [True, False, True])


def test_streams_are_independent_and_contiguous():
    buf = RolloutBuffer()
    for t in range(3):  # interleaved arrival from two arbiters
        buf.add(obs(t), [0.0], 0.0, float(t), 1.0, obs(t + 1), stream='a')
        buf.add(obs(100 + t), [0.0], 0.0, float(t), 1.0, obs(101 + t), stream='b')
    buf.cut('b')
    b = buf.as_batch()
    assert len(buf) == 6 and buf.streams == ['a', 'b']
    np.testing.assert_array_equal(b.obs[:3, 0], [0, 1, 2])
    np.testing.assert_array_equal(b.obs[3:, 0], [100, 101, 102])
    np.testing.assert_array_equal(b.ends, [False, False, True, False, False, True])


def test_algorithm_bootstraps_stretch_ends_with_its_critic():
    torch.manual_seed(0)
    policy = BetaPolicy(3, [-1.0], [1.0])
    algo = PPOAlgorithm(policy, PPOConfig(gamma=0.9, gae_lambda=0.8))
    buf = RolloutBuffer()
    buf.add(obs(0), [0.1], 0.0, 0.2, 1.0, obs(1))
    buf.cut()
    buf.add(obs(5), [0.1], 0.0, 0.3, 2.0, obs(6))
    adv, ret = algo.advantages(buf.as_batch())
    with torch.no_grad():
        v1, v6 = policy.value(torch.as_tensor(np.stack([obs(1), obs(6)]), dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(adv, [1.0 + 0.9 * v1 - 0.2, 2.0 + 0.9 * v6 - 0.3], rtol=1e-6)


def test_gae_rejects_inconsistent_flags_and_buffer_rejects_bad_values():
    with pytest.raises(ValueError):
        compute_gae(np.ones(2), np.zeros(2), np.array([True, False]), np.zeros(2, bool), np.zeros(2), 0.9, 0.9)
    buf = RolloutBuffer()
    with pytest.raises(ValueError):
        buf.add(obs(0), [np.nan], 0.0, 0.0, 0.0, obs(1))
    with pytest.raises(ValueError):
        buf.add(obs(0), [0.0], 0.0, 0.0, 0.0, np.zeros(4))
    with pytest.raises(ValueError):
        RolloutBuffer().as_batch()


def test_bc_dataset_capacity_drops_oldest():
    d = BCDataset(capacity=3)
    for k in range(5):
        d.add(obs(k), [k])
    assert len(d) == 3
    np.testing.assert_array_equal(d.actions[:, 0], [2, 3, 4])
    with pytest.raises(ValueError):
        d.add(obs(0), [np.inf])
