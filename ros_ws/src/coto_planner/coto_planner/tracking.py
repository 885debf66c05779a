"""Planned vs executed path of the TO controller on CarFlagRun, for several plan -> command mappings.

    python -m coto_planner.tracking --episodes 30
    python -m coto_planner.tracking --episodes 30 --variants steering_command=planned velocity_command_stage=1

Each variant runs the same evaluation seeds; the table gives the episode return (metres of progress per
10 s), flags reached, the path errors (where each plan put the car 1 step / on average over the horizon /
N steps ahead, against where it went) and solve statistics. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from coto_config.loading import load_dataclass

from coto_planner.config import PlannerConfig
from coto_planner.evaluation import add_planner_arguments, planner_config_from_args
from coto_planner.to_controller import TOController

DEFAULT_VARIANTS = ('steering_command=planned', 'steering_command=end_lag_compensated',
                    'steering_command=mean_lag_compensated')


def _parse_variant(text: str, base: PlannerConfig) -> PlannerConfig:
    """``'field=value,field=value'`` over ``base`` (coto_config's one ``key=value`` parser and loader)."""
    return load_dataclass(PlannerConfig, overrides=[item for item in text.split(',') if item], base=base)


def measure(config: PlannerConfig, seeds: list[int], progress: bool = False) -> dict[str, Any]:
    """Run the TO controller with ``config`` on ``seeds`` and return its figures."""
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    controller = TOController(config)
    env = CarFlagRunEnv()
    try:
        results = run_episodes(env, controller, seeds, progress=progress)
    finally:
        env.close()
    returns = np.array([r.episode_return for r in results])
    solve_times = np.array([r.info['to_solve_time_s'] for r in results])
    figures = {
        'episodes': len(results),
        'reward_mean': float(returns.mean()),
        'reward_std': float(returns.std()),
        'goals_mean': float(np.mean([r.goals_reached for r in results])),
        'to_success_share': float(np.mean([r.info['to_success'] for r in results])),
        'to_solve_time_episode_mean_s': float(solve_times.mean()),
        'to_solve_time_max_s': float(max(r.info['to_solve_time_max_s'] for r in results)),
    }
    figures.update(controller.tracking.summary())
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--episodes', type=int, default=30, help='evaluation seeds per variant (default 30)')
    parser.add_argument('--variants', nargs='+', default=list(DEFAULT_VARIANTS),
                        help='PlannerConfig changes per variant, e.g. steering_command=planned '
                             '"steering_command=planned,velocity_command_stage=1"')
    add_planner_arguments(parser)
    args = parser.parse_args(argv)
    from coto_sim.rollout import evaluation_seeds

    try:
        base = planner_config_from_args(args)
        configs = [(text, _parse_variant(text, base)) for text in args.variants]
    except ValueError as error:
        print(f'coto_planner.tracking: {error}', file=sys.stderr)
        return 2
    seeds = evaluation_seeds(args.episodes)
    rows = {}
    header = (f'{"variant":58s} {"return":>13s} {"goals":>6s} {"err 1 step":>10s} {"err mean":>9s} '
              f'{"err N":>7s} {"success":>8s}')
    print(header)
    for text, config in configs:
        figures = measure(config, seeds)
        rows[text] = figures
        print(f'{text:58s} {figures["reward_mean"]:6.2f} ± {figures["reward_std"]:4.2f} '
              f'{figures["goals_mean"]:6.2f} {100 * figures["path_error_1step_m"]:8.1f}cm '
              f'{100 * figures["path_error_horizon_mean_m"]:7.1f}cm {100 * figures["path_error_horizon_end_m"]:5.1f}cm '
              f'{100 * figures["to_success_share"]:7.2f}%', flush=True)
    print(json.dumps({'episodes': args.episodes, 'first_seed': seeds[0], 'variants': rows}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
