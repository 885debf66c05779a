"""`coto evaluate`: the paper's Table 1 rows, one at a time, on held-out seeds.

  coto evaluate --mode to --trials 100
  coto evaluate --mode ppo --policy results/ppo/policy.pt --trials 100 [--deterministic]
  coto evaluate --mode coto --policy POLICY [--deterministic]        # CoTO-PPO, or CoTO-(pure PPO)
  coto evaluate --mode policy-only --policy POLICY [--deterministic] # a CoTO-trained policy on its own

Episodes use `coto_sim.rollout.evaluation_seeds`, which no training run ever draws (see that module), so an
evaluation never replays a training episode. Per-episode rows go to a CSV; the last line printed is one JSON
object with the summary.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

MODES = ('to', 'ppo', 'coto', 'policy-only')
POLICY_MODES = ('ppo', 'coto', 'policy-only')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_planner.evaluation import add_planner_arguments

    parser.add_argument('--mode', required=True, choices=MODES,
                        help='to: trajectory optimizer only; ppo / policy-only: the policy alone; '
                             'coto: policy and TO arbitrated step by step (Algorithm 1)')
    parser.add_argument('--policy', type=Path, help='policy or checkpoint file (modes ppo, coto, policy-only)')
    parser.add_argument('--trials', type=int, default=100, help='number of episodes (default: 100)')
    parser.add_argument('--deterministic', action='store_true',
                        help="use the Beta distribution's mode instead of sampling (the TO is always deterministic)")
    parser.add_argument('--first-trial', type=int, default=0,
                        help='index of the first evaluation seed (to split a long evaluation)')
    parser.add_argument('--env-config', type=Path, help='YAML file overriding CarFlagRunConfig fields')
    parser.add_argument('--out', type=Path, help='directory for the per-episode CSV (default: runs/evaluate/...)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_arbitration_arguments(parser)
    add_planner_arguments(parser)


def add_arbitration_arguments(parser) -> None:
    parser.add_argument('--rl-margin', type=float, default=0.0, metavar='METRES',
                        help='coto: the policy wins only by a one-step reward larger than this (default 0: '
                             'Algorithm 1 as published); negative, down to -0.01: a tie band, the policy also '
                             'wins when at most that much worse, which weakens "never worse than the TO" by up '
                             'to that much per step (see coto_arbiter.arbitration.rl_wins)')
    parser.add_argument('--arbitration', choices=ARBITRATION_CHOICES, default='one-step',
                        help='coto: what the two simulated candidates are compared on: one-step, the one-step '
                             'reward (Algorithm 1 as published); lookahead, the one-step reward plus the progress '
                             'the TO predicts over its horizon from each candidate\'s end state (one more solve per '
                             'step); lookahead-best (evaluation only), the better of the TO\'s plan and the '
                             'policy\'s own rollout from there; horizon (evaluation only), each candidate '
                             'continued by its own controller in the simulator for the TO\'s horizon (the TO '
                             'replanning every step, the policy\'s mode), valued by the progress made minus the '
                             'way still to drive (docs/design.md, "What the arbiter compares")')


#: --arbitration values (coto_arbiter.arbitration.Comparison); training takes
#: ``Comparison.training_choices()`` only.
ARBITRATION_CHOICES = ('one-step', 'lookahead', 'lookahead-best', 'horizon')


def _fail(message: str) -> int:
    print(f'coto evaluate: {message}', file=sys.stderr)
    return 2


def build_controller(args: argparse.Namespace):
    """The controller for a mode; raises ValueError with a user-facing message on bad arguments."""
    if args.mode == 'to':
        from coto_arbiter.evaluation import in_process_planner_config
        from coto_planner.to_controller import TOController
        return TOController(in_process_planner_config(args))
    if args.policy is None:
        raise ValueError(f'--mode {args.mode} needs --policy FILE')
    if args.mode in ('ppo', 'policy-only'):
        from coto_learner.cli import make_policy_controller
        return make_policy_controller(args.policy, deterministic=args.deterministic)
    from coto_arbiter.evaluation import make_coto_controller
    return make_coto_controller(args.policy, deterministic=args.deterministic, planner_args=args,
                                rl_margin=args.rl_margin, comparison=args.arbitration)


def summarise(mode: str, deterministic: bool, results) -> dict:
    returns = np.array([r.episode_return for r in results], dtype=float)
    goals = np.array([r.goals_reached for r in results], dtype=float)
    summary = {
        'mode': mode,
        # The TO has no distribution to sample: it is always evaluated deterministically (paper, Table 1).
        'deterministic': True if mode == 'to' else bool(deterministic),
        'trials': len(results),
        'reward_mean': float(returns.mean()) if len(returns) else math.nan,
        'reward_std': float(returns.std()) if len(returns) else math.nan,
        'goals_mean': float(goals.mean()) if len(goals) else math.nan,
    }
    shares = [r.info['policy_share'] for r in results if 'policy_share' in r.info]
    if shares:
        # Pooled over every step of every episode, as the paper's "percent PPO actions".
        steps = np.array([r.steps for r in results if 'policy_share' in r.info], dtype=float)
        summary['policy_share'] = float(np.dot(shares, steps) / steps.sum())
    return summary


def write_csv(path: Path, results) -> None:
    extra_keys = sorted({key for r in results for key, value in r.info.items() if np.isscalar(value)})
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['episode', 'seed', 'episode_return', 'goals_reached', 'steps', *extra_keys])
        for index, r in enumerate(results):
            writer.writerow([index, r.seed, f'{r.episode_return:.6f}', r.goals_reached, r.steps,
                             *[r.info.get(key, '') for key in extra_keys]])


def evaluate(args: argparse.Namespace) -> dict:
    """Run the evaluation ``args`` describe; returns the summary (raises ValueError on bad arguments)."""
    from coto_sim.car_flag_run import CarFlagRunConfig, CarFlagRunEnv
    from coto_config.loading import load_dataclass
    from coto_sim.rollout import evaluation_seeds, run_episodes

    if args.trials < 1:
        raise ValueError('--trials must be at least 1')
    if args.first_trial < 0:
        raise ValueError('--first-trial must be >= 0')
    from coto_arbiter.arbitration import check_rl_margin
    try:
        check_rl_margin(args.rl_margin)
    except ValueError as error:
        raise ValueError(f'--{error}'.replace('rl_margin', 'rl-margin', 1)) from None
    try:
        env_config = load_dataclass(CarFlagRunConfig, args.env_config) if args.env_config else CarFlagRunConfig()
    except OSError as error:
        raise ValueError(str(error)) from error
    controller = build_controller(args)

    seeds = evaluation_seeds(args.first_trial + args.trials)[args.first_trial:]
    label = f"{args.mode}{'-det' if args.deterministic else ''}"
    out_dir = args.out or Path('runs') / 'evaluate' / f"{label}-{time.strftime('%Y%m%d-%H%M%S')}"
    env = CarFlagRunEnv(env_config)
    started = time.perf_counter()
    try:
        results = run_episodes(env, controller, seeds, progress=not args.no_progress)
    finally:
        env.close()
    summary = summarise(args.mode, args.deterministic, results)
    csv_path = out_dir / 'episodes.csv'
    write_csv(csv_path, results)
    summary.update({'policy': str(args.policy) if args.policy else None, 'first_seed': int(seeds[0]),
                    'csv': str(csv_path), 'wall_time_s': round(time.perf_counter() - started, 2)})
    (out_dir / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def run(args: argparse.Namespace) -> int:
    try:
        summary = evaluate(args)
    except (ValueError, OSError) as error:
        return _fail(str(error))
    print(json.dumps(summary))
    return 0
