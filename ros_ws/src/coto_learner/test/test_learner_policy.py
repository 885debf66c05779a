"""BetaPolicy: distribution maths against independent references, mode, scaling, gradients, normaliser."""
import math

import numpy as np
import pytest
import torch

from coto_learner.policy import BetaPolicy, PolicyServer, RunningMeanStd

LOW, HIGH = [-3.0, -0.7], [3.0, 0.7]


def make_policy(seed=0, **kw):
    torch.manual_seed(seed)
    return BetaPolicy(7, LOW, HIGH, **kw)


def beta_logpdf_reference(x, a, b):
    return (a - 1) * math.log(x) + (b - 1) * math.log(1 - x) - (math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b))


def beta_entropy_reference(a, b, n=400_001):
    """-int p log p over (0, 1) by the midpoint rule (independent of any digamma implementation)."""
    x = (np.arange(n) + 0.5) / n
    logp = (a - 1) * np.log(x) + (b - 1) * np.log1p(-x) - (math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b))
    return float(-(np.exp(logp) * logp).sum() / n)


def randomise_heads(policy, scale=3.0, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        last = policy.actor[-1]
        last.weight.copy_(torch.randn(last.weight.shape, generator=g) * scale)
        last.bias.copy_(torch.randn(last.bias.shape, generator=g) * scale)


def test_alpha_beta_are_softplus_plus_one_and_init_is_symmetric():
    p = make_policy()
    obs = torch.randn(5, 7)
    with torch.no_grad():
        dist = p.distribution(obs)
        raw = p.actor(p._features(obs))
    assert torch.allclose(dist.concentration1, torch.nn.functional.softplus(raw[:, :2]) + 1)
    assert torch.allclose(dist.concentration0, torch.nn.functional.softplus(raw[:, 2:]) + 1)
    assert torch.all(dist.concentration1 > 1) and torch.all(dist.concentration0 > 1)
    # Output gain 0.01: alpha ~= beta ~= softplus(0) + 1 at initialisation, i.e. centred actions.
    assert torch.allclose(dist.concentration1, torch.full_like(dist.concentration1, math.log(2) + 1), atol=0.05)


def test_log_prob_and_entropy_match_reference_and_are_summed_over_dimensions():
    p = make_policy()
    randomise_heads(p)
    obs = torch.randn(6, 7)
    unit = torch.rand(6, 2) * 0.98 + 0.01
    with torch.no_grad():
        log_prob, entropy, _ = p.evaluate(obs, unit)
        dist = p.distribution(obs)
    a, b = dist.concentration1.double(), dist.concentration0.double()
    for i in range(6):
        ref_lp = sum(beta_logpdf_reference(float(unit[i, d]), float(a[i, d]), float(b[i, d])) for d in range(2))
        ref_h = sum(beta_entropy_reference(float(a[i, d]), float(b[i, d])) for d in range(2))
        assert log_prob[i].item() == pytest.approx(ref_lp, abs=2e-4)
        assert entropy[i].item() == pytest.approx(ref_h, abs=2e-4)


def test_mode_formula_and_that_it_maximises_the_density():
    p = make_policy()
    randomise_heads(p)
    obs = torch.randn(8, 7)
    with torch.no_grad():
        dist = p.distribution(obs)
        mode = p.mode_unit(obs)
    a, b = dist.concentration1, dist.concentration0
    assert torch.allclose(mode, (a - 1) / (a + b - 2), atol=1e-6)
    grid = torch.linspace(1e-4, 1 - 1e-4, 20001).reshape(-1, 1, 1)
    dens = dist.log_prob(grid.expand(-1, 8, 2))
    argmax = grid.reshape(-1)[dens.argmax(0)]
    assert torch.allclose(mode, argmax, atol=1e-3)
    # act(deterministic) returns the mode (clamped away from the edges like samples) scaled to the bounds.
    res = p.act(obs.numpy(), deterministic=True)
    expected = np.array(LOW) + mode.clamp(p.action_eps, 1 - p.action_eps).double().numpy() * (np.array(HIGH) - np.array(LOW))
    np.testing.assert_allclose(res.action, expected, atol=1e-6)


def test_mode_is_finite_in_the_degenerate_uniform_case():
    p = make_policy()
    with torch.no_grad():
        p.actor[-1].weight.zero_()
        p.actor[-1].bias.fill_(-200.0)  # softplus underflows to 0: alpha = beta = 1
    with torch.no_grad():
        assert torch.allclose(p.mode_unit(torch.zeros(3, 7)), torch.full((3, 2), 0.5))


def test_samples_are_in_bounds_clamped_and_scaled():
    p = make_policy(action_eps=1e-3)
    with torch.no_grad():  # push the distributions against the edges
        p.actor[-1].weight.zero_()
        p.actor[-1].bias.copy_(torch.tensor([-30.0, 30.0, 30.0, -30.0]))
    res = p.act(np.zeros((2000, 7)))
    assert np.all(res.action >= np.array(LOW)) and np.all(res.action <= np.array(HIGH))
    unit = (res.action - np.array(LOW)) / (np.array(HIGH) - np.array(LOW))
    assert unit.min() >= 1e-3 - 1e-7 and unit.max() <= 1 - 1e-3 + 1e-7  # eps is applied in float32
    assert np.isclose(unit[:, 0].min(), 1e-3) and np.isclose(unit[:, 1].max(), 1 - 1e-3)
    assert np.all(np.isfinite(res.log_prob))
    # The reported log-prob is that of the returned (clamped) action.
    with torch.no_grad():
        lp, _, _ = p.evaluate(torch.zeros(2000, 7), p.to_unit(torch.as_tensor(res.action)))
    np.testing.assert_allclose(res.log_prob, lp.numpy(), rtol=1e-5, atol=1e-4)


def test_sample_mean_matches_distribution_mean():
    p = make_policy(seed=3)
    randomise_heads(p, scale=1.0)
    obs = np.random.default_rng(0).normal(size=7)
    res = p.act(np.repeat(obs[None], 20000, 0))
    with torch.no_grad():
        dist = p.distribution(torch.as_tensor(obs[None], dtype=torch.float32))
    unit = (res.action - np.array(LOW)) / (np.array(HIGH) - np.array(LOW))
    np.testing.assert_allclose(unit.mean(0), dist.mean[0].numpy(), atol=0.01)


def test_gradients_reach_every_parameter():
    p = make_policy()
    obs = torch.randn(16, 7)
    unit = torch.rand(16, 2) * 0.9 + 0.05
    lp, ent, v = p.evaluate(obs, unit)
    (lp.mean() + ent.mean() + v.mean() + p.mode_unit(obs).sum()).backward()
    for name, param in p.named_parameters():
        assert param.grad is not None and torch.count_nonzero(param.grad) > 0, name
    # Separate networks: the value loss alone does not touch the actor, the BC loss not the critic.
    p.zero_grad(set_to_none=True)
    p.value(obs).sum().backward()
    assert all(q.grad is None for q in p.actor.parameters())
    p.zero_grad(set_to_none=True)
    p.mode_unit(obs).sum().backward()
    assert all(q.grad is None for q in p.critic.parameters())


def test_orthogonal_init():
    p = make_policy()
    w = p.actor[0].weight.detach()  # 64 x 7: orthonormal columns scaled by sqrt(2)
    np.testing.assert_allclose((w.T @ w).numpy(), 2.0 * np.eye(7), atol=1e-5)
    assert torch.count_nonzero(p.actor[0].bias) == 0
    w_out = p.actor[-1].weight.detach()  # 4 x 64: orthonormal rows scaled by 0.01
    np.testing.assert_allclose((w_out @ w_out.T).numpy(), 1e-4 * np.eye(4), atol=1e-8)
    w_v = p.critic[-1].weight.detach()
    assert float(w_v.norm()) == pytest.approx(1.0, rel=1e-5)


def test_running_mean_std_matches_numpy_and_saves_with_policy():
    rms = RunningMeanStd(3)
    rng = np.random.default_rng(0)
    chunks = [rng.normal(loc=[1, -2, 5], scale=[0.5, 2, 3], size=(n, 3)) for n in (1, 17, 300)]
    for c in chunks:
        rms.update(c)
    data = np.concatenate(chunks)
    np.testing.assert_allclose(rms.mean.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(rms.var.numpy(), data.var(0), rtol=1e-4)
    normed = rms.normalize(torch.as_tensor(data, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(normed.mean(0), 0, atol=1e-3)
    assert np.all(np.abs(normed) <= 10.0)
    p = make_policy()
    p.obs_rms.update(rng.normal(size=(50, 7)))
    assert {'obs_rms.mean', 'obs_rms.var', 'obs_rms.count'} <= set(p.state_dict())


@pytest.mark.parametrize('bad', [np.zeros(6), np.zeros(8), np.zeros((2, 3)), [np.nan] * 7, [np.inf] * 7,
                                 'seven', np.zeros((1, 1, 7))])
def test_act_rejects_malformed_observations(bad):
    with pytest.raises(ValueError):
        make_policy().act(bad)


def test_policy_server_swaps_atomically_and_keeps_serving_old_weights():
    p = make_policy()
    server = PolicyServer(p, version=0)
    obs = np.ones(7)
    before, v0 = server.act(obs, deterministic=True)
    with torch.no_grad():  # training changes the original in place: the served snapshot must not move
        p.actor[-1].bias.add_(1.0)
    still, v_still = server.act(obs, deterministic=True)
    np.testing.assert_array_equal(before.action, still.action)
    assert v0 == v_still == 0
    server.publish(p, version=1)
    after, v1 = server.act(obs, deterministic=True)
    assert v1 == 1 and not np.allclose(after.action, before.action)
    np.testing.assert_allclose(after.action, p.act(obs, deterministic=True).action)
