#!/usr/bin/env python3
"""Why CoTO with an untrained policy falls below TO-only, and which planner options fix it: a side-by-side study.

    .venv/bin/python bench/planner_coto_study.py [--episodes 30] [--max-acceleration 5.0]

For each planner variant, on the same evaluation seeds (``coto_sim.rollout.evaluation_seeds``):

* ``TO-only``: the TO controller alone (the paper's "Trajectory Optimization" row);
* ``CoTO, untrained``: ``CoTOController(TOController(config), policy, deterministic=False)``
  with a freshly initialised Beta policy (``torch.manual_seed(0); BetaPolicy(7, [-3, -0.7], [3, 0.7])``,
  re-seeded for every variant so each samples the same random numbers), i.e. CoTO-PPO before its first
  update. The paper claims this starts at the TO's level (Algorithm 1 executes the better of the two).

Columns: episode return (metres of progress per 10 s) mean +- std over the episodes; the policy's share of
executed steps; ``flips``: the share of steps whose TO velocity command has the opposite sign of the
previous step's (the TO is asked every step in both modes, so under CoTO this is the TO's answer to the
state the executed mix of actions left); TO solve time mean / max and the share of steps that needed
escape restarts (``attempts > 1``).

Variants: ``default`` (design.md §2, the paper's terminal cost, speed changes instantly), ``accel`` (the
planned speed changes at most ``a_max*dt`` per step from the measured forward speed,
``max_acceleration_mps2``), ``running`` (``stage_distance_weight=1``: a running cost on the squared distance,
not the paper's cost) and ``both``. The planner's time budget is 10 s, so no solve is ever degraded for
lateness and the results depend on the seeds only (not on the load of the shared machine); solve times do
depend on the load. The last line is one JSON object. The measured table and what it means are in the
docstring of ``coto_planner.to_controller``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for package in ('coto_arbiter', 'coto_learner', 'coto_planner', 'coto_sim'):
    sys.path.insert(0, str(REPO / 'ros_ws' / 'src' / package))

from coto_planner.config import PlannerConfig  # noqa: E402
from coto_planner.to_controller import TOController  # noqa: E402

#: Large enough that no solve is late: the study measures behaviour, not speed (bench/planner.py does).
STUDY_BUDGET_S = 10.0


class RecordingTOController(TOController):
    """The TO controller, keeping each step's commanded velocity and solve statistics per episode."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__(config)
        self.velocities: list[list[float]] = []
        self.solve_times: list[float] = []
        self.attempts: list[int] = []
        self.degraded: list[bool] = []

    def reset(self, env: Any) -> None:
        super().reset(env)
        self.velocities.append([])

    def act(self, env: Any, observation: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        action, info = super().act(env, observation)
        self.velocities[-1].append(float(action[0]))
        self.solve_times.append(float(info['to_solve_time_s']))
        self.attempts.append(int(info['to_attempts']))
        self.degraded.append(bool(info['to_degraded']))
        return action, info


def parse_changes(text: str, base: PlannerConfig) -> dict[str, Any]:
    """``'field=value,field=value'`` -> PlannerConfig changes (coto_config's one ``key=value`` parser; the
    loader checks names, types and ranges)."""
    from coto_config.loading import load_dataclass, parse_overrides

    changes = parse_overrides([item for item in text.split(',') if item])
    try:
        load_dataclass(PlannerConfig, overrides=changes, base=base)
    except ValueError as error:
        raise SystemExit(f'planner_coto_study: {error}') from None
    return changes


def flip_share(velocities: list[list[float]]) -> float:
    """Share of consecutive step pairs (within an episode) whose velocity commands have opposite signs."""
    flips = pairs = 0
    for episode in velocities:
        v = np.asarray(episode)
        flips += int(np.count_nonzero(v[1:] * v[:-1] < 0.0))
        pairs += max(v.size - 1, 0)
    return flips / pairs if pairs else float('nan')


def run_mode(config: PlannerConfig, seeds: list[int], coto: bool) -> dict[str, Any]:
    import torch
    from coto_arbiter.in_process import CoTOController
    from coto_learner.policy import BetaPolicy
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    planner = RecordingTOController(config)
    controller: Any = planner
    if coto:
        torch.manual_seed(0)
        policy = BetaPolicy(7, [-3.0, -0.7], [3.0, 0.7])
        controller = CoTOController(planner, policy, deterministic=False)
    env = CarFlagRunEnv()
    started = time.perf_counter()
    try:
        results = run_episodes(env, controller, seeds, progress=False)
    finally:
        env.close()
    returns = np.array([r.episode_return for r in results])
    solve_times = np.array(planner.solve_times)
    figures: dict[str, Any] = {
        'return_mean': float(returns.mean()),
        'return_std': float(returns.std()),
        'goals_mean': float(np.mean([r.goals_reached for r in results])),
        'flip_share': flip_share(planner.velocities),
        'solve_time_mean_s': float(solve_times.mean()),
        'solve_time_max_s': float(solve_times.max()),
        'escape_share': float(np.mean(np.asarray(planner.attempts) > 1)),
        'degraded_share': float(np.mean(planner.degraded)),
        'wall_s': time.perf_counter() - started,
        'returns': returns.round(4).tolist(),
    }
    if coto:
        figures['policy_share'] = float(np.mean([r.info['policy_share'] for r in results]))
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--episodes', type=int, default=30, help='evaluation seeds per variant and mode (30)')
    parser.add_argument('--max-acceleration', type=float, default=5.0,
                        help='a_max of the acceleration-limited variants [m/s^2] (default 5.0)')
    parser.add_argument('--stage-distance-weight', type=float, default=1.0,
                        help='running-cost weight of the running-cost variants (default 1.0)')
    parser.add_argument('--extra', nargs='*', default=[], metavar='FIELD=VALUE[,FIELD=VALUE]',
                        help='more variants as PlannerConfig changes, e.g. '
                             'max_acceleration_mps2=5,velocity_command_stage=1')
    args = parser.parse_args(argv)
    from coto_sim.rollout import evaluation_seeds

    base = PlannerConfig(time_budget_s=STUDY_BUDGET_S)
    accel = {'max_acceleration_mps2': args.max_acceleration}
    running = {'stage_distance_weight': args.stage_distance_weight}
    variants = {
        'default': base,
        f'accel a_max={args.max_acceleration:g}': base.replace(**accel),
        f'running w={args.stage_distance_weight:g}': base.replace(**running),
        'both': base.replace(**accel, **running),
    }
    for text in args.extra:
        variants[text] = base.replace(**parse_changes(text, base))
    seeds = evaluation_seeds(args.episodes)
    width = max(20, *(len(name) for name in variants))
    header = (f'{"variant":{width}s} | {"TO-only return":>15s} {"flips":>6s} {"solve mean/max":>15s} {"escape":>6s} | '
              f'{"CoTO untrained":>15s} {"policy":>6s} {"flips":>6s} {"solve mean/max":>15s} {"escape":>6s}')
    print(f'{args.episodes} evaluation seeds from {seeds[0]}; planner time budget {STUDY_BUDGET_S:g} s', flush=True)
    print(header)
    print('-' * len(header), flush=True)
    rows: dict[str, Any] = {}
    for name, config in variants.items():
        to_only = run_mode(config, seeds, coto=False)
        coto = run_mode(config, seeds, coto=True)
        rows[name] = {'config': {k: v for k, v in config.to_dict().items() if v != getattr(base, k)},
                      'to_only': to_only, 'coto_untrained': coto}

        def cells(f: dict[str, Any]) -> str:
            return (f'{f["flip_share"]:6.1%} {1e3 * f["solve_time_mean_s"]:6.2f}/{1e3 * f["solve_time_max_s"]:5.1f} ms '
                    f'{f["escape_share"]:6.1%}')
        print(f'{name:{width}s} | {to_only["return_mean"]:6.2f} ± {to_only["return_std"]:5.2f} {cells(to_only)} | '
              f'{coto["return_mean"]:6.2f} ± {coto["return_std"]:5.2f} {coto["policy_share"]:6.1%} {cells(coto)}',
              flush=True)
    print(json.dumps({'episodes': args.episodes, 'first_seed': seeds[0], 'time_budget_s': STUDY_BUDGET_S,
                      'variants': rows}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
