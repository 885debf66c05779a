"""A trained policy as a ``coto_sim.rollout.Controller`` (evaluation, and the arbiter's in-process actor)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from .checkpoint import load_policy
from .policy import BetaPolicy


class PolicyController:
    """Acts with a :class:`BetaPolicy`: the Beta mode (``deterministic``) or samples.

    Samples come from the controller's own torch RNG stream (seeded by ``seed``), so an evaluation is
    reproducible and neither disturbs nor depends on the global RNG of a trainer in the same process.
    """

    def __init__(self, policy: BetaPolicy, deterministic: bool = False, seed: int = 0) -> None:
        self.policy = policy.eval()
        self.deterministic = bool(deterministic)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self._rng_state = torch.get_rng_state()

    def reset(self, env: Any) -> None:
        if getattr(env, 'action_space', None) is not None:
            self.policy.check_spaces(env.observation_space, env.action_space)

    def act(self, env: Any, observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        if self.deterministic:
            res = self.policy.act(observation, deterministic=True)
        else:
            with torch.random.fork_rng(devices=[]):
                torch.set_rng_state(self._rng_state)
                res = self.policy.act(observation, deterministic=False)
                self._rng_state = torch.get_rng_state()
        return res.action, {'log_prob': res.log_prob, 'value': res.value}


def make_policy_controller(policy_file: str | Path, deterministic: bool = False, seed: int = 0) -> PolicyController:
    """Controller for a policy file or checkpoint; raises ``CheckpointError`` (a ``ValueError``) on bad files."""
    policy, _ = load_policy(policy_file)
    return PolicyController(policy, deterministic=deterministic, seed=seed)
