"""Rollout storage for PPO (with stretches cut by another controller) and the BC dataset.

CoTO-PPO (design.md §4) executes, at each step, either the policy's action or the trajectory optimiser's. Only the
policy-chosen steps are PPO data. They form *stretches*: maximal runs of consecutive policy-chosen steps of one
stream (one environment / one arbiter). A stretch ends when

* the episode terminates (``terminated``: the value after it is 0),
* the episode is truncated by its time limit (``truncated``: bootstrapped with V(next_obs)),
* the next step of that stream was chosen by another controller (``cut(stream)``: bootstrapped with
  V(next_obs), the value of the state after the cut), or
* the rollout ends (the last entry of every stream is bootstrapped with V(next_obs)).

Within a stretch, GAE runs as usual; across a stretch end the advantage recursion is cut.
As a safety net, ``add`` also cuts when the new observation is not the previous entry's ``next_obs``.

With ``PPOConfig.ppo_samples = 'all'`` a TO-won step's proposal is a sample too: a one-entry stretch
``(s, a_RL, r_RL, s'_RL)`` of the shadow step, marked ``executed = False``, whose advantage is taken against the
TO's counterfactual and whose critic target is the executed step's ``r_TO + gamma V(s'_TO)``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Hashable

import numpy as np


@dataclass
class RolloutBatch:
    """Flattened rollout, streams laid out one after the other (each stream's entries contiguous, in order)."""

    obs: np.ndarray          # (n, obs_dim) raw observations
    actions: np.ndarray      # (n, act_dim) physical actions
    log_probs: np.ndarray    # (n,) log-prob of the action under the behaviour policy
    values: np.ndarray       # (n,) V(obs) under the behaviour policy
    rewards: np.ndarray      # (n,)
    next_obs: np.ndarray     # (n, obs_dim)
    ends: np.ndarray         # (n,) bool: the stretch ends after this entry
    terminated: np.ndarray   # (n,) bool: true terminal after this entry (no bootstrap)
    # The TO's counterfactual of each entry (CoTO-PPO: the candidate the policy beat), NaN where unknown:
    baseline_rewards: np.ndarray | None = None   # (n,) r_TO
    baseline_next_obs: np.ndarray | None = None  # (n, obs_dim) s'_TO
    # (n,) bool: the entry's action was executed (False: a proposal the TO beat, known from its shadow step)
    executed: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.rewards.shape[0])


def compute_gae(rewards: np.ndarray, values: np.ndarray, ends: np.ndarray, terminated: np.ndarray,
                end_values: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over contiguous stretches.

    ``end_values[i]`` is V(next_obs[i]) and is used only where ``ends[i]`` (times ``1 - terminated[i]``);
    elsewhere the next value is ``values[i + 1]``. Returns (advantages, returns = advantages + values).
    """
    n = len(rewards)
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    ends = np.asarray(ends, dtype=bool)
    terminated = np.asarray(terminated, dtype=bool)
    end_values = np.asarray(end_values, dtype=np.float64)
    if n and not ends[-1]:
        raise ValueError('compute_gae: the last entry must end its stretch')
    if np.any(terminated & ~ends):
        raise ValueError('compute_gae: a terminated entry must end its stretch')
    adv = np.zeros(n, dtype=np.float64)
    last = 0.0
    for i in range(n - 1, -1, -1):
        if ends[i]:
            next_value = 0.0 if terminated[i] else end_values[i]
            last = 0.0
        else:
            next_value = values[i + 1]
        delta = rewards[i] + gamma * next_value - values[i]
        last = delta + gamma * lam * last
        adv[i] = last
    return adv, adv + values


class RolloutBuffer:
    """PPO data of one rollout, from one or several streams (keyed by any hashable stream id)."""

    def __init__(self) -> None:
        self._streams: dict[Hashable, list[list[Any]]] = {}
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def streams(self) -> list[Hashable]:
        return list(self._streams)

    def clear(self) -> None:
        self._streams.clear()
        self._size = 0

    def add(self, obs: Any, action: Any, log_prob: float, value: float, reward: float, next_obs: Any,
            terminated: bool = False, truncated: bool = False, stream: Hashable = 0,
            baseline_reward: float = float('nan'), baseline_next_obs: Any = None, executed: bool = True) -> None:
        """Append one policy-chosen step of ``stream``; ``baseline_*`` is the outcome of the candidate it beat.

        ``executed=False``: a proposal the TO beat, from its shadow step; ``baseline_*`` is then the executed TO
        step's outcome, which it needs (a ValueError otherwise); it is a stretch of its own.
        """
        obs = np.array(obs, dtype=np.float64).reshape(-1)
        next_obs = np.array(next_obs, dtype=np.float64).reshape(-1)
        action = np.array(action, dtype=np.float64).reshape(-1)
        if obs.shape != next_obs.shape:
            raise ValueError(f'obs {obs.shape} and next_obs {next_obs.shape} differ in shape')
        for name, x in (('obs', obs), ('next_obs', next_obs), ('action', action),
                        ('log_prob', log_prob), ('value', value), ('reward', reward)):
            if not np.all(np.isfinite(x)):
                raise ValueError(f'{name} is not finite: {x}')
        entries = self._streams.setdefault(stream, [])
        if entries:
            prev = entries[-1]
            if prev[0].shape != obs.shape or prev[2].shape != action.shape:
                raise ValueError(f'stream {stream!r}: shapes changed within a rollout')
            if not prev[6] and not np.array_equal(prev[5], obs):
                prev[6] = True  # not a continuation: the previous stretch ended there
        ends = bool(terminated) or bool(truncated) or not executed
        if baseline_next_obs is not None:
            baseline_next_obs = np.array(baseline_next_obs, dtype=np.float64).reshape(-1)
            if baseline_next_obs.shape != obs.shape or not (np.all(np.isfinite(baseline_next_obs))
                                                            and np.isfinite(baseline_reward)):
                baseline_next_obs = None  # an unusable counterfactual: this entry keeps the V(s) baseline
        if not executed and baseline_next_obs is None:
            raise ValueError('a proposal that was not executed needs the executed step\'s outcome '
                             '(baseline_reward, baseline_next_obs)')
        entries.append([obs, float(log_prob), action, float(value), float(reward), next_obs, ends,
                        bool(terminated), float(baseline_reward) if baseline_next_obs is not None else float('nan'),
                        baseline_next_obs, bool(executed)])
        self._size += 1

    def cut(self, stream: Hashable = 0) -> None:
        """The next step of ``stream`` is not the policy's: its current stretch ends (bootstrapped)."""
        entries = self._streams.get(stream)
        if entries:
            entries[-1][6] = True

    def as_batch(self) -> RolloutBatch:
        rows = [e for entries in self._streams.values() for e in entries]
        if not rows:
            raise ValueError('the rollout buffer is empty')
        ends = np.array([e[6] for e in rows], dtype=bool)
        # The last entry of every stream ends its stretch (the rollout stops there).
        idx = np.cumsum([len(v) for v in self._streams.values()]) - 1
        ends[idx] = True
        return RolloutBatch(
            obs=np.stack([e[0] for e in rows]),
            actions=np.stack([e[2] for e in rows]),
            log_probs=np.array([e[1] for e in rows]),
            values=np.array([e[3] for e in rows]),
            rewards=np.array([e[4] for e in rows]),
            next_obs=np.stack([e[5] for e in rows]),
            ends=ends,
            terminated=np.array([e[7] for e in rows], dtype=bool),
            baseline_rewards=np.array([e[8] for e in rows]),
            baseline_next_obs=np.stack([e[9] if e[9] is not None else np.full_like(e[0], np.nan) for e in rows]),
            executed=np.array([e[10] for e in rows], dtype=bool),
        )


class BCDataset:
    """(observation, target action) pairs for behavioural cloning; actions in physical units.

    ``capacity=None`` keeps everything until ``clear()``; otherwise the oldest pairs are dropped first.
    """

    def __init__(self, capacity: int | None = None) -> None:
        if capacity is not None and capacity < 1:
            raise ValueError(f'capacity must be >= 1 or None, got {capacity}')
        self.capacity = capacity
        self._obs: deque[np.ndarray] = deque(maxlen=capacity)
        self._actions: deque[np.ndarray] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._obs)

    def clear(self) -> None:
        self._obs.clear()
        self._actions.clear()

    def add(self, obs: Any, action: Any) -> None:
        obs = np.array(obs, dtype=np.float64).reshape(-1)
        action = np.array(action, dtype=np.float64).reshape(-1)
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(action))):
            raise ValueError(f'BC pair is not finite: obs={obs} action={action}')
        if self._obs and (self._obs[0].shape != obs.shape or self._actions[0].shape != action.shape):
            raise ValueError('BC pair shapes differ from the dataset\'s')
        self._obs.append(obs)
        self._actions.append(action)

    @property
    def obs(self) -> np.ndarray:
        return np.stack(self._obs) if self._obs else np.zeros((0, 0))

    @property
    def actions(self) -> np.ndarray:
        return np.stack(self._actions) if self._actions else np.zeros((0, 0))


def route_step(buffer: RolloutBuffer, dataset: BCDataset, stream: Hashable, chose_policy: bool, obs: Any,
               action: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool, *,
               log_prob: float = float('nan'), value: float = float('nan'), to_action: Any = None,
               to_reward: float = float('nan'), rl_reward: float = float('nan'), to_next_obs: Any = None,
               rl_next_obs: Any = None, bc_min_gap_m: float = 0.0, ppo_samples: str = 'winners',
               bc_pairs: str = 'to_wins') -> None:
    """Algorithm 1's data rule for one executed step, shared by the in-process trainer and the learner node.

    A step the policy's action won goes to the PPO ``buffer`` with the TO's counterfactual outcome
    (``to_reward``, ``to_next_obs``) when known. A step the TO won ends the stream's stretch (the value of
    the state after it bootstraps the stretch) and becomes a BC pair ``(obs, to_action)`` (``action`` when
    ``to_action`` is None: the executed TO action), unless the TO won by no more than ``bc_min_gap_m`` of
    one-step reward (known only when both rewards are; a tie then counts as a gap of 0).

    ``ppo_samples='all'`` (:class:`coto_learner.config.PPOConfig`): a TO-won step's proposal ``action`` (with
    ``to_action`` given: ``action`` is then the policy's proposal) is also a PPO sample, from its shadow step
    (``rl_reward``, ``rl_next_obs``) against the executed TO step (``reward``, ``next_obs``), when all of them,
    ``log_prob`` and ``value`` are known; otherwise (the graph's transitions) the step is routed as with 'winners'.

    ``bc_pairs='every_step'``: a policy-won step with ``to_action`` known is also a BC pair ``(obs, to_action)``.
    """
    if chose_policy:
        buffer.add(obs, action, log_prob, value, reward, next_obs, terminated, truncated, stream=stream,
                   baseline_reward=to_reward, baseline_next_obs=to_next_obs)
        if bc_pairs == 'every_step' and to_action is not None:
            dataset.add(obs, to_action)
        return
    buffer.cut(stream)
    if ppo_samples == 'all' and to_action is not None and rl_next_obs is not None and \
            np.isfinite(rl_reward) and np.isfinite(log_prob) and np.isfinite(value):
        buffer.add(obs, action, log_prob, value, rl_reward, rl_next_obs, stream=stream,
                   baseline_reward=reward, baseline_next_obs=next_obs, executed=False)
    if bc_min_gap_m > 0.0 and np.isfinite(to_reward) and np.isfinite(rl_reward) and \
            to_reward - rl_reward <= bc_min_gap_m:
        return
    dataset.add(obs, action if to_action is None else to_action)
