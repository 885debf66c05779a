"""CarFlagRun seen through Algorithm 1: a Gymnasium wrapper whose ``step`` takes the policy's action.

``CoTOEnv.step(a_RL)`` asks the trajectory optimizer for ``a_TO``, shadow-simulates both, executes the one
with the larger one-step reward (ties to the TO) and returns what the executed step gave, with
``info['arbitration']`` saying who won and what the TO proposed. To a PPO trainer this is an ordinary environment whose steps are
sometimes "taken over" by another controller: those steps are cut out of the PPO stretches and become
behavioural-cloning pairs ``(s, a_TO)`` (design.md §4), which is exactly what ``coto_learner``'s trainer does with
``info['arbitration']``.

Because each arbitration is a deterministic function of the state, the policy's action and the planner's
warm start, an episode is still a deterministic function of its seed and the sequence of policy actions, so
the trainer's resume-by-replay stays exact.
"""
from __future__ import annotations

from typing import Any, Optional

import gymnasium
import numpy as np

from coto_arbiter.arbitration import Candidate, Source
from coto_arbiter.arbitration_config import ArbitrationConfig
from coto_arbiter.in_process import arbitrate


class CoTOEnv(gymnasium.Wrapper):
    """Wraps a CarFlagRun environment and a TO controller into the arbitrated environment of Algorithm 1."""

    def __init__(self, env: gymnasium.Env, planner: Any, arbitration: Optional[ArbitrationConfig] = None) -> None:
        super().__init__(env)
        self.planner = planner
        self.arbitration = arbitration if arbitration is not None else ArbitrationConfig()
        if not self.arbitration.arbitrates:
            raise ValueError(f"CoTOEnv arbitrates: mode must be 'coto', got {self.arbitration.mode!r}")
        if self.arbitration.rule().needs_policy:
            raise ValueError(f"CoTOEnv: comparison '{self.arbitration.comparison}' continues the policy's candidate, "
                             "and the environment does not hold the policy; use 'one-step' or 'lookahead'")
        self._observation: Optional[np.ndarray] = None
        self._last_winner = Source.TO
        self._prepared: Optional[tuple[np.ndarray, dict[str, Any]]] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None):
        observation, info = self.env.reset(seed=seed, options=options)
        self.planner.reset(self.env.unwrapped)
        self._last_winner = Source.TO
        self._prepared = None
        self._observation = observation
        return observation, info

    def prepare_next_step(self) -> None:
        """Solve the trajectory optimization for the current state now, ahead of ``step``.

        The trainer's worker processes call this right after answering a step, while the main process
        evaluates the policy: the solve overlaps with it instead of adding to it. The result is the one
        ``step`` would compute, so episodes are unchanged. A failure here is left for ``step`` to report.
        """
        if self._prepared is None and self._observation is not None:
            try:
                self._prepared = self.planner.act(self.env.unwrapped, self._observation)
            except Exception:  # noqa: BLE001 - step() solves again and raises with the real context
                self._prepared = None

    def step(self, rl_action):
        base = self.env.unwrapped
        rl_action = base.validate_action(rl_action)
        prepared, self._prepared = self._prepared, None
        to_action, planner_info = prepared if prepared is not None else self.planner.act(base, self._observation)
        to_action = base.validate_action(to_action)
        to = Candidate(to_action, Source.TO, degraded=bool(planner_info.get('to_degraded', False)))
        rl = Candidate(rl_action, Source.RL)
        verdict, (to_outcome, rl_outcome) = arbitrate(base, self.arbitration, to, rl, planner=self.planner,
                                                      likely_winner=self._last_winner)
        self._last_winner = verdict.winner
        observation, reward, terminated, truncated, info = self.env.step(verdict.action)
        self._observation = observation
        info = dict(info)
        # The key and its two required fields are coto_learner.envs.ARBITRATION_KEY's protocol.
        info['arbitration'] = {
            'chose_policy': verdict.winner is Source.RL,
            'other_action': to.action,
            'to_reward': float(verdict.to_reward),
            'rl_reward': float(verdict.rl_reward),
            'planner_degraded': to.degraded,
            # The TO's predicted progress from each end state (the look-ahead comparison; NaN for one-step).
            'to_value': float(verdict.to_value),
            'rl_value': float(verdict.rl_value),
            # The TO's counterfactual next observation: the baseline of a policy-won step's advantage
            # (PPOConfig.advantage_baseline='to').
            'to_next_obs': np.array(to_outcome.observation, dtype=np.float64),
            # The policy's shadow next observation: a lost proposal's outcome (PPOConfig.ppo_samples='all').
            'rl_next_obs': np.array(rl_outcome.observation, dtype=np.float64),
        }
        return observation, reward, terminated, truncated, info


def make_coto_carflagrun(planner: Optional[dict[str, Any]] = None, rl_margin: float = 0.0,
                         comparison: str = 'one-step', **env_config: Any) -> CoTOEnv:
    """CarFlagRun + TO controller + arbitration (module level: picklable for the trainer's worker processes).

    The keyword arguments are what a run's checkpoint keeps (``env_kwargs``): the planner's fields, the
    arbitration's margin and comparison, and CarFlagRunConfig fields."""
    from coto_config.loading import load_dataclass
    from coto_planner.config import PlannerConfig
    from coto_planner.to_controller import TOController

    from coto_arbiter.evaluation import in_process_planner_config
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

    env = CarFlagRunEnv(load_dataclass(CarFlagRunConfig, dict(env_config)))
    # No planner settings: the in-process defaults (no wall-clock deadline, so runs depend on the seed only).
    config = load_dataclass(PlannerConfig, dict(planner)) if planner else in_process_planner_config()
    return CoTOEnv(env, TOController(config), ArbitrationConfig(comparison=comparison, rl_margin=rl_margin))
