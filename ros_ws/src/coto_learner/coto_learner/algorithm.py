"""PPO (clipped surrogate, clipped value, Baselines PPO2 semantics) and behavioural cloning on a BetaPolicy."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from .buffer import BCDataset, RolloutBatch, RolloutBuffer, compute_gae
from .config import PPOConfig
from .policy import BetaPolicy


#: bc_loss 'nll': targets are kept this far inside the unit box (a Beta density grows without bound at its edge).
BC_NLL_MARGIN = 0.005


def explained_variance(y_pred: np.ndarray, y_true: np.ndarray) -> float:
    """1 - Var[y_true - y_pred] / Var[y_true] (NaN when Var[y_true] == 0), as Baselines."""
    var_y = float(np.var(y_true))
    return float('nan') if var_y == 0 else 1.0 - float(np.var(y_true - y_pred)) / var_y


def normalize_advantages(adv: torch.Tensor, centering: bool = True) -> torch.Tensor:
    """A minibatch's advantages scaled to unit size: (A - mean) / std (Baselines), or A / rms without centring.

    Without centring the signs survive: in CoTO-PPO with the TO baseline every policy-won sample has a
    positive immediate term, and centring a winners-only minibatch would push half of them down.
    """
    if centering:
        return (adv - adv.mean()) / (adv.std() + 1e-8)
    return adv / (adv.pow(2).mean().sqrt() + 1e-8)


class PPOAlgorithm:
    """Owns the optimisers and counters; ``policy`` is updated in place.

    Counters: ``env_steps`` (environment steps consumed by finished rollouts: drives the lr schedule),
    ``ppo_updates`` and ``bc_updates`` (calls that changed the weights).
    """

    def __init__(self, policy: BetaPolicy, config: PPOConfig, seed: int = 0) -> None:
        self.policy = policy
        self.config = config
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate, eps=config.adam_eps)
        self.bc_optimizer = torch.optim.Adam(policy.actor.parameters(), lr=config.bc_learning_rate,
                                             eps=config.adam_eps)
        self.generator = torch.Generator().manual_seed(int(seed))  # minibatch shuffling only
        self.env_steps = 0
        self.ppo_updates = 0
        self.bc_updates = 0

    # --- schedule --------------------------------------------------------------------------------------------
    def lr_fraction(self) -> float:
        """Baselines' linear annealing: 1 - steps done before this rollout / total steps (floored at 0)."""
        if not self.config.anneal_lr:
            return 1.0
        return max(0.0, 1.0 - self.env_steps / self.config.total_steps)

    @staticmethod
    def _set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
        for group in opt.param_groups:
            group['lr'] = lr

    # --- PPO -------------------------------------------------------------------------------------------------
    def advantages(self, batch: RolloutBatch) -> tuple[np.ndarray, np.ndarray]:
        """GAE over the batch's stretches; every stretch end is bootstrapped with the critic's V(next_obs)
        (0 after a true termination). Call before any gradient step: the critic is then the behaviour one."""
        end_values = np.zeros(len(batch))
        if batch.ends.any():
            with torch.no_grad():
                end_values[batch.ends] = self.policy.value(
                    torch.as_tensor(batch.next_obs[batch.ends], dtype=torch.float32)).double().numpy()
        advantages, returns = compute_gae(batch.rewards, batch.values, batch.ends, batch.terminated, end_values,
                                          self.config.gamma, self.config.gae_lambda)
        if self.config.advantage_baseline == 'to':
            shift = self.counterfactual_shift(batch)
            advantages = advantages + shift
            if batch.executed is not None and not batch.executed.all():
                # A proposal the TO beat (ppo_samples 'all'): the state's executed step was the TO's, so the
                # critic's target there is that step's TD target Q_TO(s) = r_TO + gamma V(s'_TO) = V(s) - shift.
                lost = ~batch.executed
                returns[lost] = batch.values[lost] - shift[lost]
        return advantages, returns

    def counterfactual_shift(self, batch: RolloutBatch) -> np.ndarray:
        """V(s) - Q_TO(s) per entry, with Q_TO(s) = r_TO + gamma * V(s'_TO) (0 where no counterfactual is known).

        Added to the GAE advantage A = delta + gamma*lambda*A', it replaces the baseline V(s) of each policy-won
        step by the value of the action it beat: A = r_RL - r_TO + gamma*(V(s'_RL) - V(s'_TO)) + the GAE tail.
        Why: a step the TO won gives the TO's outcome whatever the policy proposed, so with the baseline
        Q(s, a_TO) every TO-won sample contributes zero to the policy gradient, and training on the winners
        alone is unbiased. The returns (the critic's targets) are unchanged.
        """
        shift = np.zeros(len(batch))
        if batch.baseline_rewards is None:
            return shift
        known = np.isfinite(batch.baseline_rewards)
        if known.any():
            with torch.no_grad():
                v_to = self.policy.value(torch.as_tensor(batch.baseline_next_obs[known], dtype=torch.float32))
            v_to = v_to.double().numpy() * (~batch.terminated[known])
            q_to = batch.baseline_rewards[known] + self.config.gamma * v_to
            shift[known] = batch.values[known] - q_to
        return shift

    def minibatches(self, n: int) -> int:
        """How many minibatches an epoch over ``n`` samples has (``minibatch_size`` or ``n_minibatches``)."""
        if self.config.minibatch_size > 0:
            return max(1, -(-n // self.config.minibatch_size))
        return min(self.config.n_minibatches, n)

    def update_ppo(self, buffer: RolloutBuffer) -> dict[str, float]:
        """n_epochs of clipped-surrogate PPO over the buffer; returns averaged statistics."""
        cfg, policy = self.config, self.policy
        if len(buffer) == 0:
            return {'ppo_samples': 0.0}
        batch = buffer.as_batch()
        n = len(batch)
        obs = torch.as_tensor(batch.obs, dtype=torch.float32)
        unit_actions = policy.to_unit(torch.as_tensor(batch.actions))
        adv_np, ret_np = self.advantages(batch)
        advantages = torch.as_tensor(adv_np, dtype=torch.float32)
        returns = torch.as_tensor(ret_np, dtype=torch.float32)
        old_log_probs = torch.as_tensor(batch.log_probs, dtype=torch.float32)
        old_values = torch.as_tensor(batch.values, dtype=torch.float32)

        lr = cfg.learning_rate * self.lr_fraction()
        self._set_lr(self.optimizer, lr)
        n_mb = self.minibatches(n)
        sums = {'policy_loss': 0.0, 'value_loss': 0.0, 'entropy': 0.0, 'approx_kl': 0.0, 'clip_fraction': 0.0}
        count = 0
        policy.train()
        for _ in range(cfg.n_epochs):
            perm = torch.randperm(n, generator=self.generator)
            for mb in torch.tensor_split(perm, n_mb):
                log_prob, entropy, value = policy.evaluate(obs[mb], unit_actions[mb])
                log_ratio = log_prob - old_log_probs[mb]
                ratio = log_ratio.exp()
                adv = advantages[mb]
                if cfg.normalize_advantage and adv.numel() > 1:
                    adv = normalize_advantages(adv, cfg.advantage_centering)
                pg_loss = torch.max(-adv * ratio,
                                    -adv * ratio.clamp(1.0 - cfg.clip_range, 1.0 + cfg.clip_range)).mean()
                ret = returns[mb]
                if cfg.clip_value:
                    v_old = old_values[mb]
                    v_clipped = v_old + (value - v_old).clamp(-cfg.clip_range, cfg.clip_range)
                    v_loss = 0.5 * torch.max((value - ret).pow(2), (v_clipped - ret).pow(2)).mean()
                else:
                    v_loss = 0.5 * (value - ret).pow(2).mean()
                ent = entropy.mean()
                loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    sums['policy_loss'] += float(pg_loss)
                    sums['value_loss'] += float(v_loss)
                    sums['entropy'] += float(ent)
                    sums['approx_kl'] += float(((ratio - 1.0) - log_ratio).mean())  # k3 estimator, >= 0
                    sums['clip_fraction'] += float(((ratio - 1.0).abs() > cfg.clip_range).float().mean())
                count += 1
        policy.eval()
        if count:
            self.ppo_updates += 1
        stats = {k: v / max(count, 1) for k, v in sums.items()}
        stats.update({
            'explained_variance': explained_variance(batch.values, ret_np),
            'learning_rate': lr,
            'ppo_samples': float(n),
            'ppo_stretches': float(batch.ends.sum()),
            'advantage_mean': float(adv_np.mean()),
            'value_mean': float(batch.values.mean()),
        })
        return stats

    # --- behavioural cloning ---------------------------------------------------------------------------------
    def bc_loss(self, obs: torch.Tensor, target_unit: torch.Tensor) -> torch.Tensor:
        """Paper eq. 3: MSE between the target action and the policy's mode, both on the unit box
        (``bc_loss='mode_mse'``), plus ``bc_spread_weight`` times the policy's variance there (0: the paper);
        or the negative log-likelihood of the target under the policy (``'nll'``)."""
        if self.config.bc_loss == 'nll':
            target = target_unit.clamp(BC_NLL_MARGIN, 1.0 - BC_NLL_MARGIN)
            return -self.policy.distribution(obs).log_prob(target).sum(-1).mean()
        if self.config.bc_spread_weight == 0:
            return nn.functional.mse_loss(self.policy.mode_unit(obs), target_unit)
        mode, distribution = self.policy.mode_and_distribution(obs)     # one pass of the actor for both terms
        return (nn.functional.mse_loss(mode, target_unit)
                + self.config.bc_spread_weight * distribution.variance.mean())

    def update_bc(self, dataset: BCDataset, policy_share: float = float('nan')) -> dict[str, float]:
        """bc_epochs of minibatch Adam on the actor with the BC loss; returns the loss before and after.

        ``policy_share`` (the rollout's share of policy-won steps) scales the learning rate by
        ``1 - policy_share`` when ``bc_decay == 'policy_share'``."""
        cfg, policy = self.config, self.policy
        n = len(dataset)
        if n == 0:
            return {'bc_samples': 0.0}
        obs = torch.as_tensor(dataset.obs, dtype=torch.float32)
        target = policy.to_unit(torch.as_tensor(dataset.actions))
        with torch.no_grad():
            before = float(self.bc_loss(obs, target))
        lr = cfg.bc_learning_rate * self.lr_fraction()
        if cfg.bc_decay == 'policy_share' and np.isfinite(policy_share):
            lr *= max(0.0, 1.0 - float(policy_share))
        self._set_lr(self.bc_optimizer, lr)
        n_mb = min(cfg.bc_minibatches, n)
        params = list(policy.actor.parameters())
        policy.train()
        steps = 0
        for _ in range(cfg.bc_epochs):
            perm = torch.randperm(n, generator=self.generator)
            for mb in torch.tensor_split(perm, n_mb):
                loss = self.bc_loss(obs[mb], target[mb])
                self.bc_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                self.bc_optimizer.step()
                steps += 1
        policy.eval()
        if steps:
            self.bc_updates += 1
        with torch.no_grad():
            after = float(self.bc_loss(obs, target))
        return {'bc_loss_before': before, 'bc_loss': after, 'bc_samples': float(n), 'bc_learning_rate': lr}

    # --- one whole update ------------------------------------------------------------------------------------
    def update(self, buffer: RolloutBuffer, dataset: BCDataset | None = None, env_steps: int | None = None,
               observations: np.ndarray | None = None, policy_share: float = float('nan')) -> dict[str, float]:
        """PPO on ``buffer``, then BC on ``dataset``, then the normaliser absorbs the rollout's observations.

        The normaliser is frozen while a rollout is collected and during its update, so the stored log-probs and
        values are exactly those of the policy being updated (ratio 1 at the first minibatch). ``env_steps`` is
        the number of environment steps of this rollout (default: buffer + dataset sizes); ``observations`` the
        observations to absorb (default: the buffer's and the dataset's).
        """
        stats: dict[str, float] = {}
        stats.update(self.update_ppo(buffer))
        if dataset is not None:
            stats.update(self.update_bc(dataset, policy_share))
        if self.policy.normalize_observation:
            if observations is None:
                parts = [buffer.as_batch().obs] if len(buffer) else []
                if dataset is not None and len(dataset):
                    parts.append(dataset.obs)
                observations = np.concatenate(parts) if parts else None
            if observations is not None and len(observations):
                self.policy.obs_rms.update(observations)
        if env_steps is None:
            env_steps = len(buffer) + (len(dataset) if dataset is not None else 0)
        self.env_steps += int(env_steps)
        return stats

    # --- state for checkpoints -------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            'optimizer': self.optimizer.state_dict(),
            'bc_optimizer': self.bc_optimizer.state_dict(),
            'generator': self.generator.get_state(),
            'env_steps': self.env_steps,
            'ppo_updates': self.ppo_updates,
            'bc_updates': self.bc_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.optimizer.load_state_dict(state['optimizer'])
        self.bc_optimizer.load_state_dict(state['bc_optimizer'])
        self.generator.set_state(state['generator'])
        self.env_steps = int(state['env_steps'])
        self.ppo_updates = int(state['ppo_updates'])
        self.bc_updates = int(state['bc_updates'])
