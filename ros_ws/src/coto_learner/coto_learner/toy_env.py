"""A tiny 1-D task with a known optimum, for tests and smoke runs of the learner (no physics engine).

A point on a line must reach a goal drawn uniformly in [-1, 1]; the action is a velocity in [-1, 1] (x 0.1 per
step), the reward the potential-based progress ``|g - p| - |g - p'|`` (the same shaping as CarFlagRun), 16 steps
then truncation. Optimal play (full speed to the goal, then hold) returns ``|g|``, so the optimal expected
return is 0.5; a policy centred on 0 returns about 0.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class PointGoalEnv(gym.Env):
    metadata = {'render_modes': []}

    def __init__(self, episode_steps: int = 16, speed: float = 0.1) -> None:
        self.episode_steps = int(episode_steps)
        self.speed = float(speed)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        self._p = 0.0
        self._g = 0.0
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._g - self._p, self._p])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._p = 0.0
        self._g = float(self.np_random.uniform(-1.0, 1.0))
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        before = abs(self._g - self._p)
        self._p += self.speed * a
        self._t += 1
        reward = before - abs(self._g - self._p)
        return self._obs(), reward, False, self._t >= self.episode_steps, {'goals_reached': 0}
