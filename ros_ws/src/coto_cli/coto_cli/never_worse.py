"""`coto never-worse`: is CoTO-PPO never worse than the TO? Every snapshot of one run, on the same episodes.

  coto never-worse RUN [--trials 30] [--policy FILE@STEPS ...] [--out DIR] [--cache-dir DIR] [--no-progress]

The paper claims CoTO-PPO is never worse than the trajectory optimizer it arbitrates against. This command
evaluates every policy snapshot of the CoTO-PPO run ``RUN`` (``RUN/snapshots/policy-<steps>.pt``, written by
`coto train --snapshot-every N`) plus any ``--policy FILE@STEPS`` (e.g. older policies kept elsewhere), each in
mode ``coto`` with the deterministic policy, and the TO alone once, all over the same ``--trials`` evaluation
episodes (seeds 1,000,000,000 + i, never drawn in training) through the code of `coto evaluate`. Per point it
compares the two episode by episode (paired: a win is a higher CoTO-PPO return on the same seed, a tie a
difference within 1e-5 m).

Writes ``OUT/never_worse.csv`` (one row per point) and ``OUT/never_worse.png`` (CoTO-PPO mean ± std against
steps, the TO as a dashed line, points below it marked), and prints every point where CoTO-PPO's mean is
below the TO's. Each evaluation is cached in ``CACHE`` (default ``OUT/eval``) by the policy file's SHA-256,
the settings and the numerics (coto_cli.eval_cache, shared with `coto table1`): a rerun, or the rest of an
interrupted run, evaluates only what is missing.

Cost: one CoTO-PPO deterministic episode is 200 steps of 0.05 s, each a planner solve, a policy forward pass
and a two-candidate shadow simulation; a TO-alone episode, a planner solve and one control step a step,
takes about a third of that CPU. So ``--trials 30`` costs 30 CoTO episodes per snapshot and 30 TO episodes
once (docs/design.md, section 6, has one machine's figures).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: Returns are stored to 1e-6 m (episodes.csv); closer than this the two controllers count as tied.
TIE_TOLERANCE_M = 1e-5
CSV_NAME = 'never_worse.csv'
PNG_NAME = 'never_worse.png'


@dataclass(frozen=True)
class Point:
    """One policy to evaluate: the environment steps it was trained for and its file."""
    env_steps: int
    policy: Path
    source: str  # 'snapshot' (of RUN) or 'extra' (--policy)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_cli.evaluate import add_arbitration_arguments
    from coto_planner.evaluation import add_planner_arguments

    parser.description, parser.formatter_class = __doc__, argparse.RawDescriptionHelpFormatter
    parser.add_argument('run', type=Path, metavar='RUN', help='a CoTO-PPO training run directory')
    parser.add_argument('--trials', type=int, default=30,
                        help='evaluation episodes per point (default 30; what one costs: see above)')
    parser.add_argument('--episode-set', choices=('dev', 'test'), default='dev',
                        help="which evaluation episodes: dev (screen and tune; default) or test (claims)")
    parser.add_argument('--policy', action='append', default=[], metavar='FILE@STEPS',
                        help='also evaluate this policy or checkpoint file, trained for STEPS environment steps '
                             '(repeatable)')
    parser.add_argument('--out', type=Path, help='where never_worse.csv/.png go (default: RUN)')
    parser.add_argument('--cache-dir', type=Path, help='cached evaluations (default: OUT/eval)')
    parser.add_argument('--env-config', type=Path, help='YAML file overriding CarFlagRunConfig fields')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')
    add_arbitration_arguments(parser)
    add_planner_arguments(parser.add_argument_group('trajectory optimizer (both controllers)'))


def parse_extra(text: str) -> Point:
    """``FILE@STEPS`` -> Point; ValueError with a message otherwise."""
    from coto_cli.policy_at_steps import parse_file_at_steps

    file, env_steps = parse_file_at_steps(text, f'--policy {text!r}', 'FILE@STEPS, e.g. old/policy.pt@300000')
    return Point(env_steps, file, 'extra')


def collect_points(run_dir: Path, extras: Sequence[str]) -> list[Point]:
    from coto_learner.checkpoint import Checkpointer

    if not Path(run_dir).is_dir():
        raise ValueError(f'{run_dir}: no such run directory')
    points = [Point(steps, path, 'snapshot') for steps, path in Checkpointer(run_dir).snapshots()]
    points += [parse_extra(text) for text in extras]
    if not points:
        raise ValueError(f'{run_dir} has no snapshots/policy-*.pt (train with --snapshot-every N) and no '
                         '--policy FILE@STEPS was given: nothing to evaluate')
    return sorted(points, key=lambda point: (point.env_steps, str(point.policy)))


def compare(coto: dict[str, Any], to: dict[str, Any]) -> dict[str, Any]:
    """Unpaired means and stds, and the per-episode (paired) comparison, of two evaluations on the same seeds."""
    to_by_seed = {episode['seed']: episode['episode_return'] for episode in to['episodes']}
    coto_by_seed = {episode['seed']: episode['episode_return'] for episode in coto['episodes']}
    if set(to_by_seed) != set(coto_by_seed):
        raise ValueError('the CoTO-PPO and TO evaluations ran different episodes (seeds differ)')
    seeds = sorted(coto_by_seed)
    difference = np.array([coto_by_seed[seed] - to_by_seed[seed] for seed in seeds])
    n = len(difference)
    return {
        'trials': n, 'coto_mean': coto['reward_mean'], 'coto_std': coto['reward_std'],
        'to_mean': to['reward_mean'], 'to_std': to['reward_std'],
        'difference': coto['reward_mean'] - to['reward_mean'],
        # Paired standard error: both controllers drive the same episodes, so their scores are correlated.
        'difference_se': float(difference.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
        'wins': int((difference > TIE_TOLERANCE_M).sum()), 'ties': int((abs(difference) <= TIE_TOLERANCE_M).sum()),
        'losses': int((difference < -TIE_TOLERANCE_M).sum()),
        'policy_share': coto.get('policy_share', math.nan),
    }


COLUMNS = ('env_steps', 'policy_sha256', 'policy', 'source', 'trials', 'coto_mean', 'coto_std', 'to_mean',
           'to_std', 'difference', 'difference_se', 'wins', 'ties', 'losses', 'policy_share', 'below_to')


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: f'{row[key]:.6f}' if isinstance(row[key], float) else row[key] for key in COLUMNS})


def plot(path: Path, rows: Sequence[dict[str, Any]], trials: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from coto_cli.figures import finish_figure

    steps = np.array([row['env_steps'] for row in rows], dtype=float)
    means = np.array([row['coto_mean'] for row in rows])
    stds = np.array([row['coto_std'] for row in rows])
    to_mean, to_std = rows[0]['to_mean'], rows[0]['to_std']
    below = np.array([row['below_to'] for row in rows])
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.errorbar(steps, means, yerr=stds, color='tab:red', marker='o', ms=4, lw=1.5, capsize=3,
                label='CoTO-PPO, deterministic (mean ± std)')
    ax.axhline(to_mean, color='black', ls='--', lw=1.5, label=f'TO only ({to_mean:.2f} ± {to_std:.2f})')
    ax.axhspan(to_mean - to_std, to_mean + to_std, color='grey', alpha=0.12, lw=0)
    if below.any():
        ax.scatter(steps[below], means[below], s=90, marker='v', color='black', zorder=5,
                   label=f'below the TO ({int(below.sum())} of {len(rows)})')
    ax.set_xlabel('environment steps')
    ax.set_ylabel('episode reward (m towards the flags)')
    # Error bars reach the lower right corner: the legend goes under the axes, where it hides none of them.
    finish_figure(fig, ax, path, f'Never worse than the TO? {trials} evaluation episodes per point', legend_below=True)


def report(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Lines naming every point below the TO (all of them, however small the gap)."""
    below = [row for row in rows if row['below_to']]
    if not below:
        return [f'CoTO-PPO is at or above the TO at all {len(rows)} evaluation points.']
    lines = [f'CoTO-PPO is below the TO at {len(below)} of {len(rows)} evaluation points:']
    for row in below:
        lines.append(f"  {row['env_steps']:>9,} steps ({row['policy']}, sha256 {row['policy_sha256']}): "
                     f"CoTO-PPO {row['coto_mean']:.3f} ± {row['coto_std']:.3f} vs TO {row['to_mean']:.3f} ± "
                     f"{row['to_std']:.3f} m, difference {row['difference']:+.3f} ± {row['difference_se']:.3f} m "
                     f"(paired SE); per episode {row['wins']} wins, {row['ties']} ties, {row['losses']} losses")
    return lines


def base_config(args: argparse.Namespace):
    """The evaluation every point shares (the flags, built once), as the TO alone; a point replaces the mode
    and the policy."""
    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_arbiter.evaluation import EvaluationConfig
    from coto_config.loading import load_dataclass
    from coto_planner.evaluation import planner_config_from_args
    from coto_sim.car_flag_run import CarFlagRunConfig
    from coto_sim.rollout import EvaluationEpisodes

    from coto_cli.evaluate import arbitration_from_arguments

    arbitration_from_arguments(args)        # the flags check out before anything runs
    env = load_dataclass(CarFlagRunConfig, args.env_config) if args.env_config else CarFlagRunConfig()
    return EvaluationConfig(ArbitrationConfig(mode='to'), EvaluationEpisodes(args.episode_set, args.trials),
                            None, True, planner_config_from_args(args, in_process=True), env)


def point_config(base, args: argparse.Namespace, policy: Path):
    """CoTO-PPO with ``policy``, deterministic, arbitrated as the flags say."""
    from coto_cli.evaluate import arbitration_from_arguments

    return base.replace(arbitration=arbitration_from_arguments(args), policy=str(policy))


def never_worse(args: argparse.Namespace) -> dict[str, Any]:
    """Evaluate every point (cached), write the CSV and PNG; returns the rows and paths. ValueError on bad input."""
    from tqdm.auto import tqdm

    from coto_cli.eval_cache import cached_evaluate

    if args.trials < 1:
        raise ValueError('--trials must be at least 1')
    base = base_config(args)
    points = collect_points(args.run, args.policy)
    out = args.out if args.out is not None else args.run
    cache_dir = args.cache_dir if args.cache_dir is not None else out / 'eval'
    to = cached_evaluate(cache_dir, base, need_episodes=True)
    rows, evaluated = [], int(not to['from_cache'])
    for point in tqdm(points, disable=args.no_progress, unit='point', desc='snapshots'):
        coto = cached_evaluate(cache_dir, point_config(base, args, point.policy), need_episodes=True)
        evaluated += int(not coto['from_cache'])
        row = {'env_steps': point.env_steps, 'policy_sha256': coto['policy_sha256'][:16], 'policy': str(point.policy),
               'source': point.source, **compare(coto, to)}
        row['below_to'] = bool(row['coto_mean'] < row['to_mean'])
        rows.append(row)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / CSV_NAME, out / PNG_NAME
    write_csv(csv_path, rows)
    plot(png_path, rows, f'{args.trials} {args.episode_set}')
    return {'rows': rows, 'csv': csv_path, 'png': png_path, 'evaluated': evaluated, 'cache_dir': cache_dir,
            'seeds': base.episodes.describe()}


def run(args: argparse.Namespace) -> int:
    try:
        result = never_worse(args)
    except (ValueError, OSError) as error:
        print(f'coto never-worse: {error}', file=sys.stderr)
        return 2
    rows = result['rows']
    print('\n'.join(report(rows)))
    print(json.dumps({'csv': str(result['csv']), 'png': str(result['png']), 'points': len(rows),
                      'below_to': [row['env_steps'] for row in rows if row['below_to']],
                      'evaluated_now': result['evaluated'], 'cache_dir': str(result['cache_dir']),
                      'seeds': result['seeds']}))
    return 0
