#!/usr/bin/env python3
"""CarFlagRun control steps per second: plain step vs two-candidate shadow strategies, side by side.

Usage: ``.venv/bin/python bench/sim.py [--rounds 7] [--steps 200]``

Variants, each timed per *executed* control step (so a CoTO step with two simulated candidates and one
executed action counts once):

* ``plain``          ``env.step(a)``: one control step (5 physics steps at 100 Hz).
* ``naive``          per candidate ``saveState`` / control step / ``restoreState`` / ``removeState``,
                     then ``env.step(winner)``: 2 saves + 3 control steps + 2 restores.
* ``best``           ``env.simulate([a, b])`` then ``env.step(winner)``, the winner being the candidate with
                     the larger simulated reward (CoTO's rule): 1 save + 2 control steps + 1 restore, plus one
                     re-simulation only when the FIRST candidate wins.
* ``best_last_wins`` / ``best_first_wins``: the same with the winner forced, to show both paths.
* ``save_end_states`` the rejected alternative: snapshot every candidate's end state so that committing
                     any winner is a restore: 3 saves + 2 control steps + 2 restores; slower here because a
                     saveState costs more than the control step it would save.
* ``floor``          two control steps per executed step (SPEC §1's floor), derived from ``plain``.

Micro-benchmarks of saveState / restoreState / removeState on the same world are printed too. All
variants run interleaved, round after round, in one process, and the median round is reported: the
machine is shared, so only ratios measured side by side mean anything. The last line of the output is
one JSON object with every figure and the ratios of time per executed step to the plain step.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'ros_ws', 'src', 'coto_sim'))

from coto_sim.car_flag_run import CarFlagRunEnv  # noqa: E402


def towards_goal(observation: np.ndarray) -> np.ndarray:
    """A TO-like candidate: drive at 2 m/s steering at the flag."""
    return np.array([2.0, float(np.clip(observation[1], -0.7, 0.7))])


class Runner:
    """Runs ``steps`` executed control steps of one variant and returns the seconds it took."""

    def __init__(self, env: CarFlagRunEnv, end_state_env: CarFlagRunEnv, seed: int) -> None:
        self.env = env
        self.end_state_env = end_state_env
        end_state_env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)
        self.observation, _ = env.reset(seed=seed)
        self.episodes = 0

    def _candidates(self) -> tuple[np.ndarray, np.ndarray]:
        exploring = self.rng.uniform([-3.0, -0.7], [3.0, 0.7])
        return towards_goal(self.observation), exploring

    def _execute(self, action: np.ndarray) -> None:
        self.observation, _, terminated, truncated, _ = self.env.step(action)
        if terminated or truncated:
            self.episodes += 1
            self.observation, _ = self.env.reset(seed=self.episodes)

    def run(self, variant: str, steps: int) -> float:
        method = getattr(self, f'_{variant}')
        start = time.perf_counter()
        for _ in range(steps):
            method()
        return time.perf_counter() - start

    def _plain(self) -> None:
        self._execute(self._candidates()[0])

    def _naive(self) -> None:
        world = self.env.world
        candidates = self._candidates()
        rewards = []
        for action in candidates:
            snapshot = world.save()
            world.control_step(action[0], action[1])
            state = world.read_state()
            goal = self.env.goal
            rewards.append(self.env.distance_to_goal - float(np.hypot(goal[0] - state.x, goal[1] - state.y)))
            world.restore(snapshot)
            world.remove(snapshot)
        self._execute(candidates[int(np.argmax(rewards))])

    def _best(self) -> None:
        candidates = self._candidates()
        outcomes = self.env.simulate(candidates)
        self._execute(candidates[0] if outcomes[0].reward >= outcomes[1].reward else candidates[1])

    def _best_last_wins(self) -> None:
        candidates = self._candidates()
        self.env.simulate(candidates)
        self._execute(candidates[1])

    def _best_first_wins(self) -> None:
        candidates = self._candidates()
        self.env.simulate(candidates)
        self._execute(candidates[0])

    def _save_end_states(self) -> None:
        candidates = self._candidates()
        outcomes = self.end_state_env.simulate(candidates)
        winner = candidates[0] if outcomes[0].reward >= outcomes[1].reward else candidates[1]
        self.observation, _, terminated, truncated, _ = self.end_state_env.step(winner)
        if terminated or truncated:
            self.observation, _ = self.end_state_env.reset(seed=0)


class EndStateSnapshotEnv(CarFlagRunEnv):
    """The rejected alternative: snapshot every candidate's end state, commit the winner by restoring it.

    Built on the env's internals on purpose (this is a measurement of a design choice, not an API).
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
        self._commit(outcome)
        truncated = self._step >= self.config.episode_steps
        self._episode_running = not truncated
        return np.array(outcome.observation), outcome.reward, False, truncated, {}

    def _discard_end_states(self):
        for snapshot, _ in getattr(self, '_end_states', {}).values():
            self._world.remove(snapshot)
        if getattr(self, '_origin', None) is not None:
            self._world.remove(self._origin)
        self._origin, self._end_states = None, {}


VARIANTS = ('plain', 'naive', 'best', 'best_last_wins', 'best_first_wins', 'save_end_states')


def micro_costs(env: CarFlagRunEnv, repeats: int = 200) -> dict[str, float]:
    """Median milliseconds of saveState, restoreState, removeState and one control step."""
    world = env.world
    env.reset(seed=0)
    for _ in range(40):
        env.step([2.0, 0.3])  # moving, wheels in contact: a representative state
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
    return {name: 1e3 * statistics.median(values) for name, values in
            (('save_state_ms', save), ('control_step_ms', control), ('restore_state_ms', restore),
             ('remove_state_ms', remove))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=7, help='interleaved rounds (median reported)')
    parser.add_argument('--steps', type=int, default=200, help='executed control steps per variant per round')
    args = parser.parse_args()

    env = CarFlagRunEnv()
    end_state_env = EndStateSnapshotEnv()
    runner = Runner(env, end_state_env, seed=0)
    for variant in VARIANTS:  # warm-up: imports, caches, first contacts
        runner.run(variant, 20)
    seconds = {variant: [] for variant in VARIANTS}
    for _ in range(args.rounds):
        for variant in VARIANTS:
            seconds[variant].append(runner.run(variant, args.steps))
    micro = micro_costs(env)
    env.close()
    end_state_env.close()

    per_step_ms = {v: 1e3 * statistics.median(seconds[v]) / args.steps for v in VARIANTS}
    per_step_ms['floor'] = 2.0 * per_step_ms['plain']
    steps_per_second = {v: 1e3 / ms for v, ms in per_step_ms.items()}
    ratio = {v: ms / per_step_ms['plain'] for v, ms in per_step_ms.items()}

    descriptions = {
        'plain': 'env.step',
        'naive': 'save/step/restore per candidate + step',
        'best': 'simulate([to, rl]) + step(winner by reward)',
        'best_last_wins': 'same, last candidate wins (no re-sim)',
        'best_first_wins': 'same, first candidate wins (1 re-sim)',
        'save_end_states': 'snapshot every end state, restore winner',
        'floor': 'two control steps (SPEC floor)',
    }
    print(f'CarFlagRun shadow benchmark: {args.rounds} rounds x {args.steps} executed steps, median round')
    print(f'{"variant":<17} {"what":<44} {"steps/s":>8} {"ms/step":>8} {"x plain":>8}')
    for variant in (*VARIANTS, 'floor'):
        print(f'{variant:<17} {descriptions[variant]:<44} {steps_per_second[variant]:8.0f} '
              f'{per_step_ms[variant]:8.3f} {ratio[variant]:8.2f}')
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
        'micro_ms': {k: round(v, 4) for k, v in micro.items()},
    }))


if __name__ == '__main__':
    main()
