"""The horizon comparison's world, outside the arbiter: a CarFlagRun of its own, kept in step with the real sim.

The horizon comparison (``coto_arbiter.comparisons.Horizon``) continues each candidate by its own controller in
the exact simulator for the TO's horizon. In process that is the trainer's or evaluator's env, planner and policy
(``coto_arbiter.in_process.horizon_values``). In the graph, the real sim is busy with the episode and the planner
node with the real plans, so a *continuation node* holds the same three things itself: a CarFlagRun replica, a TO
controller and the policy. It is told where the real world is by what determines it exactly - the episode's
reset seed and every command executed since (CarFlagRun is a deterministic function of them, and shadow
simulations leave no trace) - and it keeps its TO controller's warm start where the planner node's is by making
the same real plan at every step (the planner node runs the very same controller: its plans are bit for bit the
in-process ones). So a continuation answered here is the in-process one, bit for bit, and several nodes can serve
one arbiter (or sit on other hosts) with nothing to share but the requests.

:class:`ContinuationWorld` is the core (no rclpy); ``continuation_node`` is its node::

    world = ContinuationWorld(CarFlagRunConfig(), planner_config, policy, policy_version=3)
    answer = world.answer(seed, executed, question)        # ContinuationAnswer(values, paths, ...)

A request whose history is not a continuation of the world's (another seed, a command that differs, fewer
commands than it has) resets the replica and replays the episode from its seed: exact, at one control step and
one solve per executed step.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

from coto_arbiter.comparisons import ContinuationQuestion


@dataclass(frozen=True)
class ContinuationAnswer:
    """What a continuation node answers (coto_interfaces/Continue)."""

    values: tuple[float, float]                       # [V_TO, V_RL] [m]
    to_path_xy: tuple[float, ...]                     # x0, y0, x1, y1, ... [m]
    rl_path_xy: tuple[float, ...]
    policy_version: int
    replayed_steps: int                               # control steps replayed to get in step (0: it was)
    to_matches: bool                                  # the TO candidate is this world's own plan's command
    compute_time_s: float


class ContinuationWorld:
    """A CarFlagRun, a TO controller and a policy, in step with the real episode on request."""

    def __init__(self, env_config: Any, planner_config: Any, policy: Any, policy_version: int = 0) -> None:
        from coto_planner.to_controller import TOController
        from coto_sim.car_flag_run import CarFlagRunEnv

        self.env = CarFlagRunEnv(env_config)
        self.planner = TOController(planner_config)
        self.policy = policy
        self.policy_version = int(policy_version)
        self._seed: Optional[int] = None
        self._executed: list[tuple[float, float]] = []   # the commands this world has executed since its reset
        self._planned = 0                                 # real plans made this episode (one per step reached)
        self._observation: Optional[np.ndarray] = None
        self._to_action: Optional[np.ndarray] = None      # this world's TO command for the current step
        self.replays = 0

    def close(self) -> None:
        self.env.close()

    def set_planner(self, planner_config: Any) -> None:
        """Plan with ``planner_config`` from now on (the planner node's, changed at run time): a new TO controller,
        brought in step by the next request's replay."""
        from coto_planner.to_controller import TOController

        self.planner = TOController(planner_config)
        self._seed = None

    def set_policy(self, policy: Any, version: int) -> None:
        """Continue the policy's candidates with ``policy`` (the learner's version ``version``) from now on."""
        self.policy, self.policy_version = policy, int(version)

    # ------------------------------------------------------------------ in step with the real episode
    def _reset(self, seed: int) -> None:
        self._observation, _ = self.env.reset(seed=int(seed))
        self.planner.reset(self.env)
        self._seed, self._executed, self._planned, self._to_action = int(seed), [], 0, None

    def _plan(self) -> None:
        """The real plan of the current step, as the planner node makes it (its warm start moves on with it)."""
        action, _ = self.planner.act(self.env, self._observation)
        self._to_action = np.asarray(action, dtype=np.float64)
        self._planned += 1

    def step_to(self, seed: int, executed: Sequence[Sequence[float]]) -> int:
        """Bring the world to the real episode's current step: reset with ``seed``, then ``executed``. Returns the
        control steps it replayed (0 when it was there already)."""
        executed = [(float(command[0]), float(command[1])) for command in executed]
        mine = self._executed
        if self._seed != int(seed) or len(executed) < len(mine) or executed[:len(mine)] != mine:
            self._reset(seed)
            self.replays += 1
            mine = self._executed
        replayed = 0
        for command in executed[len(mine):]:
            if self._planned == len(mine):       # the step's real plan, before its command is executed
                self._plan()
            self._observation, *_ = self.env.step(np.array(command, dtype=np.float64))
            mine.append(command)
            replayed += 1
        if self._planned == len(mine):
            self._plan()
        return replayed

    # ------------------------------------------------------------------ the question
    def answer(self, seed: int, executed: Sequence[Sequence[float]], question: ContinuationQuestion,
               policy_version: Optional[int] = None) -> ContinuationAnswer:
        """The horizon comparison's two values for the step after ``executed`` of the episode seeded ``seed``.

        ValueError when the question asks for a policy version this world does not hold (its continuation would
        not be the policy that proposed the candidate)."""
        from coto_arbiter.in_process import horizon_values

        started = time.perf_counter()
        wanted = question.policy_version if policy_version is None else policy_version
        if int(wanted) != self.policy_version:
            raise ValueError(f'the candidate came from policy version {wanted}; this continuation holds version '
                             f'{self.policy_version}')
        replayed = self.step_to(seed, executed)
        if not np.array_equal(np.asarray(question.goal_xy, dtype=float), np.asarray(self.env.goal, dtype=float)):
            raise ValueError(f'the question\'s goal {tuple(question.goal_xy)} is not this episode\'s at step '
                             f'{len(self._executed)} ({tuple(float(g) for g in self.env.goal)})')
        paths: dict[int, np.ndarray] = {}
        values = horizon_values(self.env, self.planner, self.policy, question, paths=paths)
        return ContinuationAnswer(
            (float(values[0]), float(values[1])), tuple(paths.get(0, np.empty((0, 2))).ravel().tolist()),
            tuple(paths.get(1, np.empty((0, 2))).ravel().tolist()), self.policy_version, replayed,
            bool(np.array_equal(self._to_action, np.asarray(question.actions[0], dtype=np.float64))),
            time.perf_counter() - started)
