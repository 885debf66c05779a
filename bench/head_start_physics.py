#!/usr/bin/env python3
"""Physics a lock-step CoTO step costs the sim under three head-start rules: counts, not times (portable).

The arbiter's head start (``ArbiterCore.head_start``) shadow-simulates the policy's candidate while the plan is
awaited; the proposal's simulation then lists both candidates in :func:`simulation_order` (the previous winner
last) and the sim simulates the one not yet simulated. This replays that sequence against ``CarFlagRunEnv``
with random candidates and a winner that repeats the previous one with probability ``persistence`` (winners
come in runs), and counts PyBullet control steps (replays included) and ``saveState`` calls per executed step:

* ``never``: no head start (the in-process loop's physics);
* ``always``: a head start on every step (an earlier rule, for comparison);
* ``after a TO win``: only when the policy's candidate is simulated first anyway (today's rule).

    python bench/head_start_physics.py [--steps 200] [--seeds 3]
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from coto_arbiter.arbitration import Source, head_start_pays, simulation_order
from coto_sim import racecar
from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv

RULES = ('never', 'always', 'after a TO win')


class PhysicsCount:
    """Counts RacecarWorld.control_step and .save calls while installed."""

    def __init__(self) -> None:
        self.control_steps = self.saves = 0
        self._originals = (racecar.RacecarWorld.control_step, racecar.RacecarWorld.save)

    def __enter__(self) -> 'PhysicsCount':
        control_step, save = self._originals

        def counted_control_step(world, *args, **kwargs):
            self.control_steps += 1
            return control_step(world, *args, **kwargs)

        def counted_save(world, *args, **kwargs):
            self.saves += 1
            return save(world, *args, **kwargs)
        racecar.RacecarWorld.control_step, racecar.RacecarWorld.save = counted_control_step, counted_save
        return self

    def __exit__(self, *exc) -> None:
        racecar.RacecarWorld.control_step, racecar.RacecarWorld.save = self._originals


def episode(rule: str, persistence: float, steps: int, seed: int) -> tuple[float, float]:
    """(control steps, saves) per executed step over one episode of ``steps`` steps."""
    rng = np.random.default_rng(seed)
    env = CarFlagRunEnv(CarFlagRunConfig())
    env.reset(seed=seed)
    low, high = [-3.0, -0.7], [3.0, 0.7]
    last = Source.TO
    with PhysicsCount() as count:
        for _ in range(steps):
            actions = {Source.TO: rng.uniform(low, high), Source.RL: rng.uniform(low, high)}
            winner = last if rng.random() < persistence else (Source.RL if last is Source.TO else Source.TO)
            order = simulation_order(last)
            if rule == 'always' or (rule == 'after a TO win' and head_start_pays(last)):
                env.simulate([actions[Source.RL]])
            env.simulate([actions[source] for source in order])
            env.step(actions[winner])
            last = winner
    env.close()
    return count.control_steps / steps, count.saves / steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=200, help='steps per episode')
    parser.add_argument('--seeds', type=int, default=3, help='episodes (seeds 0..N-1) per cell')
    args = parser.parse_args(argv)
    result = {'bench': 'head_start_physics', 'steps': args.steps, 'seeds': args.seeds, 'cells': []}
    print('winner persistence  rule              control steps / step   saves / step')
    for persistence in (0.5, 0.8, 0.95):
        for rule in RULES:
            counts = np.array([episode(rule, persistence, args.steps, seed) for seed in range(args.seeds)])
            control_steps, saves = counts.mean(axis=0)
            print(f'{persistence:18.2f}  {rule:16s} {control_steps:12.2f} {saves:18.2f}')
            result['cells'].append({'persistence': persistence, 'rule': rule,
                                    'control_steps_per_step': round(float(control_steps), 3),
                                    'saves_per_step': round(float(saves), 3)})
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
