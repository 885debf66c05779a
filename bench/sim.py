#!/usr/bin/env python3
"""CarFlagRun control steps per second: plain step vs two-candidate shadow strategies, side by side.

Usage: ``.venv/bin/python bench/sim.py [--rounds 7] [--steps 200]``

Each variant drives its own env through the same kind of CoTO loop -- candidates ``[a_to, a_rl]`` (a
TO-like "steer at the flag at 2 m/s" and a uniformly random one), winner = larger simulated reward --
and is timed per *executed* control step:

* ``plain``            ``env.step(a_to)`` only: one control step (5 physics steps at 100 Hz), no shadow.
* ``naive``            per candidate ``saveState`` / control step / ``restoreState`` / ``removeState``, then
                       ``env.step(winner)``: 2 saves + 3 control steps + 2 restores.
* ``best``             ``env.simulate([a_to, a_rl])`` + ``env.step(winner)`` with the default
                       ``shadow_checkpoint_interval=2``: one save every other step, the other steps replay
                       one control step from the previous snapshot instead.
* ``best_interval_1``  the same, saving the real state at every step.
* ``best_last_wins`` / ``best_first_wins``: ``best`` with the winner forced, to show both commit paths
                       (the last candidate is committed for free; the first is re-simulated).
* ``save_end_states``  the rejected alternative: snapshot every candidate's end state so that committing
                       any winner is a restore: 3 saves + 2 control steps + 2 restores.
* ``floor``            two control steps per executed step (design.md §1), derived from ``plain``.

Micro-costs of saveState / restoreState / removeState / one control step on the same world are printed
too. The variants run interleaved, round after round, in one process, and the median round is reported:
the machine is shared, so only ratios measured side by side mean anything. The last line of the output
is one JSON object with every figure and the ratios of time per executed step to the plain step.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Callable

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'ros_ws', 'src', 'coto_sim'))

from coto_sim.car_flag_run import CarFlagRunEnv  # noqa: E402


class EndStateSnapshotEnv(CarFlagRunEnv):
    """The rejected alternative: snapshot every candidate's end state, commit the winner by restoring it.

    Built on the env's internals on purpose: this measures a design choice, it is not an API.
    """

    def simulate(self, actions):
        validated = [self.validate_action(a) for a in actions]
        self._discard_end_states()
        self._origin = self._world.save()
        self._end_states = {}
        outcomes = []
        for index, action in enumerate(validated):
            if index:
                self._world.restore(self._origin)
            self._world.control_step(action[0], action[1])
            outcome = self._evaluate()
            self._end_states[action.tobytes()] = (self._world.save(), outcome)
            outcomes.append(outcome)
        self._world.restore(self._origin)
        return outcomes

    def step(self, action):
        action = self.validate_action(action)
        cached = getattr(self, '_end_states', {}).get(action.tobytes())
        if cached is None:
            return super().step(action)
        snapshot, outcome = cached
        self._world.restore(snapshot)
        self._world.apply_command(action[0], action[1])
        self._discard_end_states()
        self._checkpoint = None  # the base class's replay bookkeeping is not used by this strategy
        self._commit(outcome, action)
        truncated = self._step >= self.config.episode_steps
        self._episode_running = not truncated
        return np.array(outcome.observation), outcome.reward, False, truncated, {}

    def _discard_end_states(self):
        for snapshot, _ in getattr(self, '_end_states', {}).values():
            self._world.remove(snapshot)
        if getattr(self, '_origin', None) is not None:
            self._world.remove(self._origin)
        self._origin, self._end_states = None, {}


class Loop:
    """One env driven by one strategy; ``run(steps)`` returns the seconds ``steps`` executed steps took."""

    def __init__(self, env: CarFlagRunEnv, strategy: Callable[['Loop'], np.ndarray], seed: int = 0) -> None:
        self.env = env
        self.strategy = strategy
        self.rng = np.random.default_rng(seed)
        self.observation, _ = env.reset(seed=seed)
        self.episodes = 0

    def candidates(self) -> list[np.ndarray]:
        towards_flag = np.array([2.0, float(np.clip(self.observation[1], -0.7, 0.7))])
        exploring = self.rng.uniform([-3.0, -0.7], [3.0, 0.7])
        return [towards_flag, exploring]

    def run(self, steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            action = self.strategy(self)
            self.observation, _, terminated, truncated, _ = self.env.step(action)
            if terminated or truncated:
                self.episodes += 1
                self.observation, _ = self.env.reset(seed=self.episodes)
        return time.perf_counter() - start


def plain(loop: Loop) -> np.ndarray:
    return loop.candidates()[0]


def naive(loop: Loop) -> np.ndarray:
    world, env = loop.env.world, loop.env
    candidates = loop.candidates()
    rewards = []
    for action in candidates:
        snapshot = world.save()
        world.control_step(action[0], action[1])
        state = world.read_state()
        goal = env.goal
        rewards.append(env.distance_to_goal - float(np.hypot(goal[0] - state.x, goal[1] - state.y)))
        world.restore(snapshot)
        world.remove(snapshot)
    return candidates[int(np.argmax(rewards))]


def by_reward(loop: Loop) -> np.ndarray:
    candidates = loop.candidates()
    first, second = loop.env.simulate(candidates)
    return candidates[0] if first.reward >= second.reward else candidates[1]  # ties to TO, as CoTO


def last_wins(loop: Loop) -> np.ndarray:
    candidates = loop.candidates()
    loop.env.simulate(candidates)
    return candidates[-1]


def first_wins(loop: Loop) -> np.ndarray:
    candidates = loop.candidates()
    loop.env.simulate(candidates)
    return candidates[0]


def make_loops() -> dict[str, Loop]:
    return {
        'plain': Loop(CarFlagRunEnv(), plain),
        'naive': Loop(CarFlagRunEnv(), naive),
        'best': Loop(CarFlagRunEnv(), by_reward),
        'best_interval_1': Loop(CarFlagRunEnv(shadow_checkpoint_interval=1), by_reward),
        'best_last_wins': Loop(CarFlagRunEnv(), last_wins),
        'best_first_wins': Loop(CarFlagRunEnv(), first_wins),
        'save_end_states': Loop(EndStateSnapshotEnv(), by_reward),
    }


DESCRIPTIONS = {
    'plain': 'env.step',
    'naive': 'save/step/restore per candidate + step',
    'best': 'simulate([to, rl]) + step(winner), interval 2',
    'best_interval_1': 'same, saving the real state every step',
    'best_last_wins': 'best, last candidate wins (no re-sim)',
    'best_first_wins': 'best, first candidate wins (re-sim)',
    'save_end_states': 'snapshot every end state, restore winner',
    'floor': 'two control steps (the floor, design.md §1)',
}


def micro_costs(repeats: int = 200) -> dict[str, float]:
    """Median milliseconds of saveState, restoreState, removeState and one control step, on a moving car."""
    env = CarFlagRunEnv()
    world = env.world
    env.reset(seed=0)
    for _ in range(40):
        env.step([2.0, 0.3])
    save, restore, remove, control = [], [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        snapshot = world.save()
        t1 = time.perf_counter()
        world.control_step(2.0, 0.3)
        t2 = time.perf_counter()
        world.restore(snapshot)
        t3 = time.perf_counter()
        world.remove(snapshot)
        t4 = time.perf_counter()
        save.append(t1 - t0)
        control.append(t2 - t1)
        restore.append(t3 - t2)
        remove.append(t4 - t3)
    env.close()
    return {name: 1e3 * statistics.median(values) for name, values in
            (('save_state_ms', save), ('control_step_ms', control), ('restore_state_ms', restore),
             ('remove_state_ms', remove))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=7, help='interleaved rounds (median reported)')
    parser.add_argument('--steps', type=int, default=200, help='executed control steps per variant per round')
    args = parser.parse_args()

    loops = make_loops()
    for loop in loops.values():  # warm-up: first contacts, caches
        loop.run(20)
    seconds: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(args.rounds):
        for name, loop in loops.items():
            seconds[name].append(loop.run(args.steps))
    for loop in loops.values():
        loop.env.close()
    micro = micro_costs()

    per_step_ms = {name: 1e3 * statistics.median(values) / args.steps for name, values in seconds.items()}
    per_step_ms['floor'] = 2.0 * per_step_ms['plain']
    steps_per_second = {name: 1e3 / ms for name, ms in per_step_ms.items()}
    ratio = {name: ms / per_step_ms['plain'] for name, ms in per_step_ms.items()}

    print(f'CarFlagRun shadow benchmark: {args.rounds} rounds x {args.steps} executed steps, median round')
    print(f'{"variant":<17} {"what":<46} {"steps/s":>8} {"ms/step":>8} {"x plain":>8}')
    for name in per_step_ms:
        print(f'{name:<17} {DESCRIPTIONS[name]:<46} {steps_per_second[name]:8.0f} {per_step_ms[name]:8.3f} '
              f'{ratio[name]:8.2f}')
    print('micro-costs (median ms): ' + ', '.join(f'{k[:-3]} {v:.3f}' for k, v in micro.items()))
    print(f'best vs floor: {per_step_ms["best"] / per_step_ms["floor"]:.2f}x; '
          f'naive vs best: {per_step_ms["naive"] / per_step_ms["best"]:.2f}x')
    print(json.dumps({
        'benchmark': 'sim',
        'rounds': args.rounds,
        'steps_per_round': args.steps,
        'steps_per_second': {k: round(v, 1) for k, v in steps_per_second.items()},
        'ms_per_step': {k: round(v, 4) for k, v in per_step_ms.items()},
        'ratio_to_plain': {k: round(v, 3) for k, v in ratio.items()},
        'best_vs_floor': round(per_step_ms['best'] / per_step_ms['floor'], 3),
        'naive_vs_best': round(per_step_ms['naive'] / per_step_ms['best'], 3),
        'micro_ms': {k: round(v, 4) for k, v in micro.items()},
    }))


if __name__ == '__main__':
    main()
