"""Beta actor-critic with a running observation normaliser (design.md §3). No ROS, no environment dependency.

Conventions
-----------
* Observations are passed *raw*; the policy normalises them with its own running statistics (saved with it).
* Actions are exchanged in the physical units of the action space (``[low, high]`` per dimension). Internally the
  Beta distribution lives on the unit box ``(0, 1)^d``; ``to_unit``/``from_unit`` map between the two.
* ``log_prob`` is the log-density of the *unit* action (summed over dimensions). It differs from the density of
  the physical action by the constant ``sum(log(high - low))``, which cancels in every PPO ratio.
"""

from __future__ import annotations

import copy
import math
import threading
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from torch.distributions import Beta

from .numerics import ensure_portable

ensure_portable(torch)  # every path that acts or trains builds a BetaPolicy: one place for portable MKL


class RunningMeanStd(nn.Module):
    """Running mean / variance of observations (parallel-variance update, as Baselines' ``RunningMeanStd``).

    The statistics are float64 buffers, so they are part of ``state_dict()`` and travel with the policy.
    Starts at mean 0, var 1, count 1e-4 (Baselines' initial count), i.e. the identity until data arrive.
    """

    def __init__(self, dim: int, epsilon: float = 1e-8, clip: float = 10.0) -> None:
        super().__init__()
        self.epsilon = float(epsilon)
        self.clip = float(clip)
        self.register_buffer('mean', torch.zeros(dim, dtype=torch.float64))
        self.register_buffer('var', torch.ones(dim, dtype=torch.float64))
        self.register_buffer('count', torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, batch: np.ndarray | torch.Tensor) -> None:
        x = torch.as_tensor(np.asarray(batch, dtype=np.float64)).reshape(-1, self.mean.shape[0])
        n = x.shape[0]
        if n == 0:
            return
        b_mean = x.mean(0)
        b_var = x.var(0, unbiased=False)
        delta = b_mean - self.mean
        tot = self.count + n
        new_mean = self.mean + delta * n / tot
        m2 = self.var * self.count + b_var * n + delta.pow(2) * self.count * n / tot
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / tot)
        self.count.copy_(tot)

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(obs.dtype)
        std = torch.sqrt(self.var + self.epsilon).to(obs.dtype)
        return torch.clamp((obs - mean) / std, -self.clip, self.clip)


def _mlp(sizes: Sequence[int], out_gain: float) -> nn.Sequential:
    """tanh MLP with orthogonal init: hidden layers gain sqrt(2), output layer ``out_gain``, biases 0."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, gain=out_gain if last else math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


@dataclass
class ActResult:
    """What ``act`` returns. Scalars for one observation, arrays (leading batch axis) for a batch."""

    action: np.ndarray          # physical units, float64
    log_prob: np.ndarray | float  # log-density of the unit action, summed over dimensions
    value: np.ndarray | float   # V(s)


class BetaPolicy(nn.Module):
    """Separate policy and value MLPs; Beta(alpha, beta) per action dimension with alpha, beta = softplus(x) + c.

    ``min_concentration`` c is 1 by default (the usual Beta policy: every head unimodal, or flat). Below 1 a head
    may also be U-shaped, its mass at both ends of its range, or J-shaped, at one end: the TO's speed is full
    forward or full back, a choice a unimodal head can only average. The deterministic action is then the mode
    where the head has one inside the range, else the end holding more of the mass (:meth:`_mode_of_heads`).
    """

    def __init__(self, obs_dim: int, action_low: Sequence[float], action_high: Sequence[float],
                 hidden_sizes: Sequence[int] = (64, 64), obs_clip: float = 10.0, action_eps: float = 1e-6,
                 normalize_observation: bool = True, min_concentration: float = 1.0) -> None:
        super().__init__()
        low = np.asarray(action_low, dtype=np.float64).reshape(-1)
        high = np.asarray(action_high, dtype=np.float64).reshape(-1)
        if obs_dim < 1:
            raise ValueError(f'obs_dim must be >= 1, got {obs_dim}')
        if low.shape != high.shape or low.size == 0:
            raise ValueError(f'action bounds must be two non-empty vectors of one length, got {low} and {high}')
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f'action bounds must be finite with high > low, got low={low} high={high}')
        if not 0.0 < min_concentration <= 1.0:
            raise ValueError(f'min_concentration must be in (0, 1], got {min_concentration}')
        self.min_concentration = float(min_concentration)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(low.size)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.action_eps = float(action_eps)
        self.normalize_observation = bool(normalize_observation)
        self.register_buffer('action_low', torch.as_tensor(low))
        self.register_buffer('action_high', torch.as_tensor(high))
        self.obs_rms = RunningMeanStd(self.obs_dim, clip=obs_clip)
        self.actor = _mlp([self.obs_dim, *self.hidden_sizes, 2 * self.act_dim], out_gain=0.01)
        self.critic = _mlp([self.obs_dim, *self.hidden_sizes, 1], out_gain=1.0)

    # --- description (saved in checkpoints and policy files to rebuild the module) ---------------------------
    def spec(self) -> dict[str, Any]:
        return {
            'obs_dim': self.obs_dim,
            'action_low': self.action_low.tolist(),
            'action_high': self.action_high.tolist(),
            'hidden_sizes': list(self.hidden_sizes),
            'obs_clip': self.obs_rms.clip,
            'action_eps': self.action_eps,
            'normalize_observation': self.normalize_observation,
            'min_concentration': self.min_concentration,
        }

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> 'BetaPolicy':
        return cls(obs_dim=int(spec['obs_dim']), action_low=spec['action_low'], action_high=spec['action_high'],
                   hidden_sizes=spec['hidden_sizes'], obs_clip=float(spec['obs_clip']),
                   action_eps=float(spec['action_eps']), normalize_observation=bool(spec['normalize_observation']),
                   # files written before the option hold unimodal heads
                   min_concentration=float(spec.get('min_concentration', 1.0)))

    @classmethod
    def from_config(cls, obs_dim: int, action_low: Sequence[float], action_high: Sequence[float],
                    config: Any) -> 'BetaPolicy':
        """A fresh policy with a PPOConfig's network settings (the in-process trainer's and the learner node's)."""
        return cls(obs_dim, action_low, action_high, hidden_sizes=config.hidden_sizes, obs_clip=config.obs_clip,
                   action_eps=config.action_eps, normalize_observation=config.normalize_observation,
                   min_concentration=config.min_concentration)

    # --- action-space maps -----------------------------------------------------------------------------------
    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """Physical action -> unit box, clamped to [eps, 1 - eps] (float32)."""
        a = torch.as_tensor(action, dtype=torch.float64)
        u = (a - self.action_low) / (self.action_high - self.action_low)
        return u.clamp(self.action_eps, 1.0 - self.action_eps).to(torch.float32)

    def from_unit(self, unit: torch.Tensor) -> torch.Tensor:
        """Unit box -> physical action (float64)."""
        return self.action_low + unit.to(torch.float64) * (self.action_high - self.action_low)

    # --- network heads ---------------------------------------------------------------------------------------
    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.to(torch.float32)
        return self.obs_rms.normalize(obs) if self.normalize_observation else obs

    def _softplus_heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = nn.functional.softplus(self.actor(x))
        return out[..., :self.act_dim], out[..., self.act_dim:]

    def distribution(self, obs: torch.Tensor) -> Beta:
        """The per-dimension Beta distribution for raw observations ``obs`` (batch x obs_dim)."""
        return self._beta(*self._softplus_heads(self._features(obs)))

    def _beta(self, sa: torch.Tensor, sb: torch.Tensor) -> Beta:
        return Beta(sa + self.min_concentration, sb + self.min_concentration, validate_args=False)

    def mode_unit(self, obs: torch.Tensor) -> torch.Tensor:
        """Differentiable mode (alpha - 1) / (alpha + beta - 2) on the unit box (see :meth:`_mode_of_heads`)."""
        return self._mode_of_heads(*self._softplus_heads(self._features(obs)))

    def mode_and_distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, Beta]:
        """:meth:`mode_unit` and :meth:`distribution` of ``obs`` from one pass of the actor."""
        sa, sb = self._softplus_heads(self._features(obs))
        return self._mode_of_heads(sa, sb), self._beta(sa, sb)

    def _mode_of_heads(self, sa: torch.Tensor, sb: torch.Tensor) -> torch.Tensor:
        """The deterministic unit action of heads sa, sb = softplus(x).

        With c = 1: sp_a / (sp_a + sp_b), as sp = alpha - 1 (no cancellation); tiny terms make the degenerate
        uniform case (both softplus underflowing to 0) return 0.5 instead of NaN. With c < 1 and alpha, beta > 1
        the same mode; otherwise the density has no interior peak and the action is the end with more mass:
        0 where alpha < beta, else 1 (a U-shaped head's larger end, a J-shaped head's only one)."""
        tiny = 1e-12
        if self.min_concentration == 1.0:
            return (sa + tiny) / (sa + sb + 2 * tiny)
        below = 1.0 - self.min_concentration          # alpha - 1 = sa - below
        ea, eb = sa - below, sb - below
        inside = (ea > 0) & (eb > 0)
        peak = ea.clamp_min(tiny) / (ea.clamp_min(tiny) + eb.clamp_min(tiny))
        return torch.where(inside, peak, (sa >= sb).to(sa.dtype))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self._features(obs)).squeeze(-1)

    def evaluate(self, obs: torch.Tensor, unit_actions: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(log_prob, entropy, value) of unit actions under the current parameters, for the PPO loss."""
        x = self._features(obs)
        dist = self._beta(*self._softplus_heads(x))
        return dist.log_prob(unit_actions).sum(-1), dist.entropy().sum(-1), self.critic(x).squeeze(-1)

    def check_spaces(self, observation_space: Any, action_space: Any) -> None:
        """Raise ``ValueError`` (one line) unless this policy was made for these spaces: as many observations,
        as many action dimensions, the same action bounds. A policy trained for other bounds would be
        rescaled silently and act wrongly."""
        obs_dim = int(np.prod(getattr(observation_space, 'shape', ()) or (0,)))
        if obs_dim != self.obs_dim:
            raise ValueError(f'the policy takes {self.obs_dim} observations, the environment gives {obs_dim}')
        low = np.asarray(action_space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(action_space.high, dtype=np.float64).reshape(-1)
        mine_low, mine_high = self.action_low.numpy(), self.action_high.numpy()
        if low.shape != mine_low.shape:
            raise ValueError(f'the policy has {self.act_dim} action dimensions, the environment {low.size}')
        if not (np.allclose(low, mine_low) and np.allclose(high, mine_high)):
            raise ValueError(f'policy action bounds {mine_low.tolist()}..{mine_high.tolist()} do not match the '
                             f"environment's {low.tolist()}..{high.tolist()}")

    # --- acting ----------------------------------------------------------------------------------------------
    def check_observation(self, obs: Any) -> np.ndarray:
        """Raise ``ValueError`` unless ``obs`` is a finite (obs_dim,) or (n, obs_dim) array."""
        try:
            arr = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'observation is not numeric: {exc}') from None
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.obs_dim:
            raise ValueError(f'observation must have {self.obs_dim} values, got shape {arr.shape}')
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'observation contains NaN or infinity: {arr.tolist()}')
        return arr

    @torch.no_grad()
    def mode_actions(self, obs: Any) -> np.ndarray:
        """The deterministic action (physical) for a batch of raw observations, shape (n, action_dim): the
        ``action`` of ``act(obs, deterministic=True)``, bit for bit, without the log-prob and the critic (a
        rollout of the policy, ``coto_arbiter.continuation``, needs only this)."""
        arr = self.check_observation(obs).reshape(-1, self.obs_dim)
        unit = self._mode_of_heads(*self._softplus_heads(self._features(torch.as_tensor(arr))))
        return self.from_unit(unit.clamp(self.action_eps, 1.0 - self.action_eps)).numpy()

    @torch.no_grad()
    def act(self, obs: Any, deterministic: bool = False) -> ActResult:
        """Action (physical), log-prob and value for a raw observation or a batch of them.

        Stochastic: a Beta sample clamped to [eps, 1 - eps]. Deterministic: the mode. The log-prob is that of
        the returned action (so a deterministic act reports the density at the mode).
        """
        arr = self.check_observation(obs)
        single = arr.ndim == 1
        x = self._features(torch.as_tensor(arr.reshape(-1, self.obs_dim)))
        sa, sb = self._softplus_heads(x)
        dist = self._beta(sa, sb)
        if deterministic:
            unit = self._mode_of_heads(sa, sb)
        else:
            unit = dist.sample()
        unit = unit.clamp(self.action_eps, 1.0 - self.action_eps)
        log_prob = dist.log_prob(unit).sum(-1)
        value = self.critic(x).squeeze(-1)
        action = self.from_unit(unit).numpy()
        if single:
            return ActResult(action=action[0], log_prob=float(log_prob[0]), value=float(value[0]))
        return ActResult(action=action, log_prob=log_prob.numpy().astype(np.float64),
                         value=value.numpy().astype(np.float64))


class PolicyServer:
    """Serves ``act`` from an immutable snapshot of a policy while another thread trains the original.

    ``publish`` deep-copies the trained policy *outside* the lock and then swaps one reference, so a concurrent
    ``act`` sees either the old or the new weights (never a mix) and is never blocked by an update.
    """

    def __init__(self, policy: BetaPolicy, version: int = 0) -> None:
        self._lock = threading.Lock()
        self._snapshot: tuple[BetaPolicy, int] = (self._freeze(policy), int(version))

    @staticmethod
    def _freeze(policy: BetaPolicy) -> BetaPolicy:
        snap = copy.deepcopy(policy).eval()
        for p in snap.parameters():
            p.requires_grad_(False)
        return snap

    def publish(self, policy: BetaPolicy, version: int) -> None:
        snap = self._freeze(policy)
        with self._lock:
            self._snapshot = (snap, int(version))

    @property
    def version(self) -> int:
        return self._snapshot[1]

    def snapshot(self) -> tuple[BetaPolicy, int]:
        """The served policy and its version, as one pair (read once: never a new policy with an old version)."""
        return self._snapshot

    @property
    def policy(self) -> BetaPolicy:
        return self._snapshot[0]

    def act(self, obs: Any, deterministic: bool = False) -> tuple[ActResult, int]:
        with self._lock:
            snap, version = self._snapshot
        return snap.act(obs, deterministic), version
