"""CoTO-PPO's learner options (PPOConfig): the TO-baselined advantage, minibatches sized in samples,
normalisation without centring, BC filtered by the TO's margin and BC fading with the policy share, and the one
routing rule of Algorithm 1 that the trainer and the learner node share."""
import math

import numpy as np
import pytest
import torch

from coto_learner.algorithm import PPOAlgorithm, normalize_advantages
from coto_learner.buffer import BCDataset, RolloutBuffer, route_step
from coto_learner.config import PPOConfig
from coto_learner.policy import BetaPolicy

OBS_DIM = 3


def make_algo(**config):
    torch.manual_seed(0)
    settings = PPOConfig(**config)
    policy = BetaPolicy(OBS_DIM, [-1.0, -1.0], [1.0, 1.0], normalize_observation=False,
                        min_concentration=settings.min_concentration)
    return PPOAlgorithm(policy, settings, seed=0)


def value(algo, obs):
    with torch.no_grad():
        return float(algo.policy.value(torch.as_tensor(np.asarray(obs, dtype=np.float32)[None]))[0])


def test_the_to_baseline_gives_the_counterfactual_advantage_of_algorithm_1():
    """A one-step stretch: A = r_RL - r_TO + gamma * (V(s'_RL) - V(s'_TO)); V(s) drops out."""
    algo = make_algo(advantage_baseline='to', gamma=0.9, gae_lambda=0.5)
    s, s_rl, s_to = [0.1, 0.2, 0.3], [0.5, -0.4, 0.9], [-1.0, 0.7, 0.2]
    buffer = RolloutBuffer()
    buffer.add(s, [0.0, 0.0], -1.0, value(algo, s), 0.03, s_rl, stream=0, baseline_reward=0.01,
               baseline_next_obs=s_to)
    advantages, returns = algo.advantages(buffer.as_batch())
    expected = 0.03 - 0.01 + 0.9 * (value(algo, s_rl) - value(algo, s_to))
    assert advantages[0] == pytest.approx(expected, abs=1e-6)
    # The critic's target is the ordinary return r + gamma V(s'), whatever the baseline of the policy.
    assert returns[0] == pytest.approx(0.03 + 0.9 * value(algo, s_rl), abs=1e-6)


def test_the_to_baseline_keeps_the_gae_tail_and_leaves_unknown_counterfactuals_alone():
    algo_cf = make_algo(advantage_baseline='to', gamma=0.9, gae_lambda=0.5)
    algo_v = make_algo(advantage_baseline='value', gamma=0.9, gae_lambda=0.5)
    states = [[0.1 * k, -0.2 * k, 0.05 * k] for k in range(4)]
    buffer = RolloutBuffer()
    # Step 0 carries the TO's outcome, step 1 does not (e.g. a transition from the graph), step 2 does.
    for k, (baseline_reward, baseline_obs) in enumerate([(0.0, [1.0, 1.0, 1.0]), (math.nan, None),
                                                         (0.02, [0.3, 0.3, 0.3])]):
        buffer.add(states[k], [0.1, 0.1], -1.0, value(algo_v, states[k]), 0.01 * (k + 1), states[k + 1],
                   stream=0, baseline_reward=baseline_reward, baseline_next_obs=baseline_obs)
    batch = buffer.as_batch()
    plain, _ = algo_v.advantages(batch)
    counterfactual, _ = algo_cf.advantages(batch)
    shift = counterfactual - plain
    assert shift[1] == 0.0
    for k, r_to, s_to in ((0, 0.0, [1.0, 1.0, 1.0]), (2, 0.02, [0.3, 0.3, 0.3])):
        assert shift[k] == pytest.approx(value(algo_v, states[k]) - (r_to + 0.9 * value(algo_v, s_to)), abs=1e-6)
    # The tail of step 0 is the plain GAE of the steps after it (their own baselines are V).
    assert plain[0] - (batch.rewards[0] + 0.9 * batch.values[1] - batch.values[0]) == \
        pytest.approx(0.9 * 0.5 * plain[1], abs=1e-9)


def test_a_terminal_step_values_the_tos_next_state_at_zero():
    algo = make_algo(advantage_baseline='to', gamma=0.9)
    buffer = RolloutBuffer()
    buffer.add([0.0, 0.0, 0.0], [0.0, 0.0], -1.0, 0.5, 1.0, [1.0, 1.0, 1.0], terminated=True, stream=0,
               baseline_reward=0.4, baseline_next_obs=[2.0, 2.0, 2.0])
    advantages, _ = algo.advantages(buffer.as_batch())
    assert advantages[0] == pytest.approx(1.0 - 0.4, abs=1e-9)


def test_a_non_finite_counterfactual_falls_back_to_the_value_baseline():
    buffer = RolloutBuffer()
    buffer.add([0.0] * 3, [0.0, 0.0], -1.0, 0.5, 1.0, [1.0] * 3, baseline_reward=0.2,
               baseline_next_obs=[math.nan, 0.0, 0.0])
    assert math.isnan(buffer.as_batch().baseline_rewards[0])


def test_minibatches_sized_in_samples():
    assert make_algo(minibatch_size=64).minibatches(650) == 11
    assert make_algo(minibatch_size=64).minibatches(10) == 1
    assert make_algo().minibatches(650) == 32       # Baselines: n_minibatches equal parts
    assert make_algo().minibatches(20) == 20


def test_normalisation_without_centring_keeps_every_winner_positive():
    adv = torch.tensor([0.1, 0.2, 0.3, 0.4])
    assert (normalize_advantages(adv, centering=True) < 0).sum() == 2
    scaled = normalize_advantages(adv, centering=False)
    assert torch.all(scaled > 0)
    assert float(scaled.pow(2).mean()) == pytest.approx(1.0, rel=1e-5)


def test_bc_fades_with_the_policy_share():
    dataset = BCDataset()
    for k in range(8):
        dataset.add([0.1 * k, 0.0, 0.0], [0.5, -0.5])
    fading = make_algo(bc_decay='policy_share', anneal_lr=False, bc_epochs=1)
    constant = make_algo(anneal_lr=False, bc_epochs=1)
    assert fading.update_bc(dataset, policy_share=0.75)['bc_learning_rate'] == pytest.approx(0.25 * 3e-4)
    assert constant.update_bc(dataset, policy_share=0.75)['bc_learning_rate'] == pytest.approx(3e-4)
    assert fading.update_bc(dataset)['bc_learning_rate'] == pytest.approx(3e-4)  # share unknown: no fading


def test_route_step_sends_policy_wins_to_ppo_and_to_wins_to_bc():
    buffer, dataset = RolloutBuffer(), BCDataset()
    obs = [[0.1 * k, 0.0, 0.0] for k in range(4)]
    route_step(buffer, dataset, 0, True, obs[0], [0.2, 0.2], 0.01, obs[1], False, False, log_prob=-1.0,
               value=0.3, to_reward=0.005, to_next_obs=[9.0, 9.0, 9.0])
    route_step(buffer, dataset, 0, False, obs[1], [0.7, 0.7], 0.02, obs[2], False, False, to_action=[0.7, 0.7])
    route_step(buffer, dataset, 0, True, obs[2], [0.1, 0.1], 0.01, obs[3], False, False, log_prob=-1.0, value=0.3)
    batch = buffer.as_batch()
    assert len(batch) == 2 and batch.ends.tolist() == [True, True]   # the TO's step cut the stretch
    assert batch.baseline_rewards[0] == 0.005 and math.isnan(batch.baseline_rewards[1])
    assert np.array_equal(dataset.actions, [[0.7, 0.7]])


def test_with_every_step_pairs_a_policy_win_is_also_cloned_to_the_tos_action():
    buffer, dataset = RolloutBuffer(), BCDataset()
    obs = [[0.1 * k, 0.0, 0.0] for k in range(3)]
    route_step(buffer, dataset, 0, True, obs[0], [0.2, 0.2], 0.01, obs[1], False, False, log_prob=-1.0,
               value=0.3, to_action=[0.6, 0.6], bc_pairs='every_step')
    route_step(buffer, dataset, 0, False, obs[1], [0.7, 0.7], 0.02, obs[2], False, False, to_action=[0.5, 0.5],
               bc_pairs='every_step')
    route_step(buffer, dataset, 0, True, obs[2], [0.1, 0.1], 0.01, obs[0], False, False, log_prob=-1.0,
               value=0.3, bc_pairs='every_step')       # the graph's transitions: no TO candidate, no pair
    assert len(buffer.as_batch()) == 2                  # PPO still learns from the two wins
    assert np.array_equal(dataset.actions, [[0.6, 0.6], [0.5, 0.5]])
    assert np.array_equal(dataset.obs, [obs[0], obs[1]])


def test_every_step_pairs_refuse_a_gap_filter():
    with pytest.raises(ValueError, match="bc_pairs 'every_step' clones the TO whoever won"):
        PPOConfig(bc_pairs='every_step', bc_min_gap_m=0.002)


def test_route_step_clones_only_clear_to_wins_when_asked():
    buffer, dataset = RolloutBuffer(), BCDataset()
    for to_reward, rl_reward in ((0.010, 0.009), (0.010, 0.005), (0.010, 0.010)):
        route_step(buffer, dataset, 0, False, [0.0] * 3, [0.5, 0.5], to_reward, [0.0] * 3, False, False,
                   to_reward=to_reward, rl_reward=rl_reward, bc_min_gap_m=0.002)
    assert len(dataset) == 1          # only the 5 mm win; the 1 mm win and the tie are not cloned
    route_step(buffer, dataset, 0, False, [0.0] * 3, [0.5, 0.5], 0.01, [0.0] * 3, False, False,
               to_reward=0.01, rl_reward=0.01, bc_min_gap_m=0.0)
    assert len(dataset) == 2          # the paper: every TO-won step, ties included


def test_with_all_samples_a_lost_proposal_is_a_one_step_sample_against_the_executed_to_step():
    """ppo_samples 'all': the TO-won step's proposal enters the buffer from its shadow step, as its own stretch,
    with A = r_RL - r_TO + gamma (V(s'_RL) - V(s'_TO)) and the critic's target the executed r_TO + gamma V(s'_TO);
    the policy-won step before it keeps its bootstrapped stretch, and BC is unchanged."""
    algo = make_algo(advantage_baseline='to', ppo_samples='all', gamma=0.9, gae_lambda=0.5)
    s0, s1, s1_to, s1_rl = [0.1, 0.2, 0.3], [0.2, 0.1, 0.0], [0.4, -0.3, 0.2], [-0.5, 0.6, 0.1]
    buffer, dataset = RolloutBuffer(), BCDataset()
    route_step(buffer, dataset, 0, True, s0, [0.2, 0.2], 0.01, s1, False, False, log_prob=-1.0,
               value=value(algo, s0), to_reward=0.005, to_next_obs=[9.0, 9.0, 9.0], ppo_samples='all')
    route_step(buffer, dataset, 0, False, s1, [0.3, -0.3], 0.02, s1_to, False, False, log_prob=-1.2,
               value=value(algo, s1), to_action=[0.7, 0.7], to_reward=0.02, rl_reward=0.004, rl_next_obs=s1_rl,
               ppo_samples='all')
    batch = buffer.as_batch()
    assert len(batch) == 2 and batch.ends.tolist() == [True, True] and batch.executed.tolist() == [True, False]
    np.testing.assert_array_equal(batch.actions[1], [0.3, -0.3])     # the proposal, not the TO's action
    assert np.array_equal(dataset.actions, [[0.7, 0.7]])              # the TO's action is still cloned
    advantages, returns = algo.advantages(batch)
    q_to = 0.02 + 0.9 * value(algo, s1_to)
    assert advantages[1] == pytest.approx(0.004 + 0.9 * value(algo, s1_rl) - q_to, abs=1e-6)
    assert returns[1] == pytest.approx(q_to, abs=1e-6)
    # The winner before it: bootstrapped with V(s1) at the cut, its critic target the ordinary return.
    assert returns[0] == pytest.approx(0.01 + 0.9 * value(algo, s1), abs=1e-6)
    # 'winners' (the paper) and a transition without the shadow outcome (the graph) leave the proposal out.
    for samples, rl_next_obs in (('winners', s1_rl), ('all', None)):
        buffer = RolloutBuffer()
        route_step(buffer, BCDataset(), 0, False, s1, [0.3, -0.3], 0.02, s1_to, False, False, log_prob=-1.2,
                   value=0.1, to_action=[0.7, 0.7], to_reward=0.02, rl_reward=0.004, rl_next_obs=rl_next_obs,
                   ppo_samples=samples)
        assert len(buffer) == 0


def test_a_proposal_that_was_not_executed_needs_the_executed_outcome():
    with pytest.raises(ValueError, match="executed step's outcome"):
        RolloutBuffer().add([0.0] * 3, [0.0, 0.0], -1.0, 0.5, 0.01, [1.0] * 3, executed=False)


def test_all_samples_need_the_to_baseline():
    with pytest.raises(ValueError, match="ppo_samples 'all' needs advantage_baseline 'to'"):
        PPOConfig(ppo_samples='all')


@pytest.mark.parametrize('key,value', [('advantage_baseline', 'q'), ('bc_decay', 'linear'),
                                       ('minibatch_size', -1), ('bc_min_gap_m', -0.1), ('ppo_samples', 'some'),
                                       ('bc_loss', 'huber'), ('bc_spread_weight', -1.0),
                                       ('min_concentration', 0.0), ('min_concentration', 1.5), ('bc_pairs', 'all')])
def test_bad_option_values_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        PPOConfig.from_dict({key: value})


def test_the_spread_weight_needs_the_mode_mse():
    with pytest.raises(ValueError, match="bc_spread_weight needs bc_loss 'mode_mse'"):
        PPOConfig(bc_loss='nll', bc_spread_weight=1.0)


def test_the_spread_weight_places_the_samples_near_the_cloned_action():
    """bc_spread_weight: the mode goes to the TO's action as with the mode MSE alone, and the policy's samples
    gather around it (their mean squared distance to the action falls by far more)."""
    obs = [[0.1 * k, -0.05 * k, 0.2] for k in range(16)]
    target = np.array([0.6, -0.35])            # make_algo's policy acts in [-1, 1] x [-1, 1]
    batch = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
    results = {}
    for weight in (0.0, 1.0):
        algo = make_algo(bc_spread_weight=weight, anneal_lr=False, bc_epochs=30, bc_minibatches=4,
                         bc_learning_rate=3e-3)
        dataset = BCDataset()
        for o in obs:
            dataset.add(o, target)
        stats = algo.update_bc(dataset)
        assert stats['bc_loss'] < stats['bc_loss_before']
        with torch.no_grad():
            mode = algo.policy.from_unit(algo.policy.mode_unit(batch)).numpy()
            samples = algo.policy.from_unit(algo.policy.distribution(batch).sample((64,))).numpy()
        results[weight] = (np.abs(mode - target).mean(), ((samples - target) ** 2).sum(-1).mean())
    assert results[0.0][0] < 0.05 and results[1.0][0] < 0.05             # both clone the action
    assert results[1.0][1] < 0.5 * results[0.0][1], results              # the samples come closer to it


@pytest.mark.parametrize('min_concentration', [1.0, 0.2])
def test_the_spread_loss_is_the_mode_mse_plus_the_weighted_variance_from_one_pass(min_concentration):
    """The spread loss reads the mode and the variance from one pass of the actor: the same numbers as
    mode_unit and distribution, which each run it again."""
    algo = make_algo(bc_spread_weight=0.7, min_concentration=min_concentration)
    obs = torch.as_tensor([[0.1 * k, -0.3 * k, 0.2] for k in range(8)], dtype=torch.float32)
    target = torch.full((8, 2), 0.3)
    mode, distribution = algo.policy.mode_and_distribution(obs)
    assert torch.equal(mode, algo.policy.mode_unit(obs))
    assert torch.equal(distribution.variance, algo.policy.distribution(obs).variance)
    expected = (torch.nn.functional.mse_loss(algo.policy.mode_unit(obs), target)
                + 0.7 * algo.policy.distribution(obs).variance.mean())
    assert float(algo.bc_loss(obs, target)) == pytest.approx(float(expected), rel=1e-6)


def test_the_likelihood_bc_loss_narrows_the_spread_and_moves_the_mode():
    """bc_loss 'nll': the policy's mode moves to the TO's action, as with the mode MSE, and its entropy falls by
    much more (the mode MSE narrows it only as a side effect)."""
    obs = [[0.1 * k, -0.05 * k, 0.2] for k in range(16)]
    target = [0.6, -0.35]                      # make_algo's policy acts in [-1, 1] x [-1, 1]
    results = {}
    for loss in ('mode_mse', 'nll'):
        algo = make_algo(bc_loss=loss, anneal_lr=False, bc_epochs=30, bc_minibatches=4, bc_learning_rate=3e-3)
        dataset = BCDataset()
        for o in obs:
            dataset.add(o, target)
        batch = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        with torch.no_grad():
            entropy_before = float(algo.policy.distribution(batch).entropy().sum(-1).mean())
        stats = algo.update_bc(dataset)
        assert stats['bc_loss'] < stats['bc_loss_before']
        with torch.no_grad():
            mode = algo.policy.from_unit(algo.policy.mode_unit(batch)).numpy()
            entropy_after = float(algo.policy.distribution(batch).entropy().sum(-1).mean())
        results[loss] = (np.abs(mode - target).mean(), entropy_after - entropy_before)
    assert results['nll'][0] < 0.05 and results['mode_mse'][0] < 0.05      # both clone the action
    assert results['nll'][1] < results['mode_mse'][1] - 1.0                # the likelihood narrows it, by > 1 nat


def test_heads_below_one_clone_a_choice_of_ends_instead_of_averaging_it_into_a_stop():
    """The TO drives full speed forward or full speed back from states the policy cannot tell apart. Unimodal
    heads (c = 1) cloned by the mode MSE average the two into a stop; with c < 1 and the likelihood, the speed
    head becomes U-shaped: its samples go to both ends and its deterministic action is one of them."""
    obs = [[0.1 * k, -0.05 * k, 0.2] for k in range(16)]
    batch = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
    speeds = {}
    for settings in ({'bc_loss': 'mode_mse'}, {'bc_loss': 'nll', 'min_concentration': 0.2}):
        algo = make_algo(anneal_lr=False, bc_epochs=60, bc_minibatches=4, bc_learning_rate=3e-3, **settings)
        dataset = BCDataset()
        for o in obs:
            dataset.add(o, [1.0, 0.0])
            dataset.add(o, [-1.0, 0.0])
        algo.update_bc(dataset)
        with torch.no_grad():
            mode = algo.policy.from_unit(algo.policy.mode_unit(batch)).numpy()[:, 0]
            samples = algo.policy.from_unit(algo.policy.distribution(batch).sample((64,))).numpy()[..., 0]
        speeds[settings['bc_loss']] = (np.abs(mode).mean(), (np.abs(samples) > 0.9).mean())
    assert speeds['mode_mse'][0] < 0.2, speeds            # a stop
    assert speeds['nll'][0] == pytest.approx(1.0), speeds  # an end
    assert speeds['nll'][1] > 0.3, speeds                 # samples near an end (a flat head: 10 %)


@pytest.mark.parametrize('alpha_minus_c, beta_minus_c, expected', [
    (0.9, 0.4, 1.0),     # J-shaped towards 1: alpha = 1.1, beta = 0.6
    (0.1, 0.5, 0.0),     # U-shaped, alpha < beta: more mass at 0
    (0.5, 0.1, 1.0),     # U-shaped, alpha > beta: more mass at 1
    (0.1, 3.0, 0.0),     # J-shaped towards 0
    (2.8, 1.8, 2.0 / 3.0),  # alpha, beta > 1: the interior mode (alpha - 1) / (alpha + beta - 2)
])
def test_the_deterministic_action_of_heads_below_one(alpha_minus_c, beta_minus_c, expected):
    policy = BetaPolicy(3, [0.0], [1.0], min_concentration=0.2)
    mode = policy._mode_of_heads(torch.tensor([alpha_minus_c]), torch.tensor([beta_minus_c]))
    assert float(mode[0]) == pytest.approx(expected)


def test_the_concentration_travels_with_the_policy_and_older_files_mean_unimodal():
    policy = BetaPolicy(3, [0.0], [1.0], min_concentration=0.3)
    assert BetaPolicy.from_spec(policy.spec()).min_concentration == 0.3
    older = {k: v for k, v in policy.spec().items() if k != 'min_concentration'}
    assert BetaPolicy.from_spec(older).min_concentration == 1.0
    with pytest.raises(ValueError, match='min_concentration'):
        BetaPolicy(3, [0.0], [1.0], min_concentration=0.0)
