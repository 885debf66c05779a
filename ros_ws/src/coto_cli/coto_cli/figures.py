"""`coto figures`: the paper's Fig. 4 (learning curves) and Fig. 5 (share of PPO actions) from training logs.

  coto figures --ppo RUN [RUN ...] --coto RUN [RUN ...] --budget 300000 --to-reward R [--to-std S] --out DIR
               [--long-ppo RUN ... --long-coto RUN ... --long-budget 1000000]

Every RUN is a `coto train` directory; its ``progress.csv`` has one row per update. Each curve is the
mean over the seeds of ``ep_reward_mean_100`` (the reward of the last 100 training episodes) or of
``policy_share`` (CoTO-PPO only: the share of executed actions that were the policy's), linearly
interpolated onto a common grid of environment steps that starts where every seed has logged and ends at the
budget; the band spans the minimum to the maximum over the seeds. The TO alone (``--to-reward``, e.g. the
``reward_mean`` of `coto evaluate --mode to`) is a dashed line, with its ``--to-std`` as a light band.

Writes into ``OUT``: ``fig4_reward.png/.csv`` and ``fig5_policy_share.png/.csv`` for the seed set, the same
with ``_long`` for the long runs if given, and ``figures.json`` (the runs, their lengths, the final values).
Each CSV holds the plotted mean, min and max per grid step. A run shorter than its budget is an error: a
truncated curve would look like a finished one.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

REWARD = 'ep_reward_mean_100'
SHARE = 'policy_share'
REWARD_LABEL = 'episode reward (m towards the flags)'
STEPS_LABEL = 'environment steps'


class FiguresError(ValueError):
    """Bad input to `coto figures`; the message is one line."""


@dataclass(frozen=True)
class Run:
    path: Path
    steps: np.ndarray
    columns: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        return int(self.steps[-1])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description, parser.formatter_class = __doc__, argparse.RawDescriptionHelpFormatter
    # nargs='*' so that an empty or missing list gets our one-line message rather than argparse's usage text.
    parser.add_argument('--ppo', nargs='*', type=Path, default=[], metavar='RUN', help='pure PPO runs, one per seed')
    parser.add_argument('--coto', nargs='*', type=Path, default=[], metavar='RUN', help='CoTO-PPO runs, one per seed')
    parser.add_argument('--budget', type=int, default=300_000, help='environment steps per seed run (default 300k)')
    parser.add_argument('--to-reward', type=float, required=True, metavar='METRES',
                        help='episode reward mean of the TO alone (coto evaluate --mode to)')
    parser.add_argument('--to-std', type=float, default=None, metavar='METRES',
                        help='its standard deviation over the evaluation episodes (drawn as a light band)')
    parser.add_argument('--long-ppo', nargs='*', type=Path, default=[], metavar='RUN', help='long pure PPO run(s)')
    parser.add_argument('--long-coto', nargs='*', type=Path, default=[], metavar='RUN', help='long CoTO-PPO run(s)')
    parser.add_argument('--long-budget', type=int, default=1_000_000,
                        help='environment steps of the long runs (default 1M)')
    parser.add_argument('--grid-points', type=int, default=300, help='points of the common step grid (default 300)')
    parser.add_argument('--out', type=Path, required=True, help='directory for the PNG, CSV and JSON files')


def load_run(path: Path, columns: Sequence[str]) -> Run:
    """The ``columns`` of ``path/progress.csv`` against env_steps; FiguresError on anything unusable."""
    from coto_learner.training_log import CSV_NAME

    path = Path(path)
    if not path.is_dir():
        raise FiguresError(f'{path}: no such run directory')
    csv_path = path / CSV_NAME
    if not csv_path.is_file():
        raise FiguresError(f'{csv_path}: no such file (is {path} a coto train run?)')
    with csv_path.open(newline='') as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
        fields = reader.fieldnames or []
    if rows and None in rows[-1].values():
        rows.pop()  # a row the trainer of a live run is still appending
    missing = [name for name in ('env_steps', *columns) if name not in fields]
    if missing:
        raise FiguresError(f'{csv_path}: no column {", ".join(missing)}'
                           + (' (policy_share is logged by CoTO-PPO runs only)' if SHARE in missing else ''))
    if not rows:
        raise FiguresError(f'{csv_path}: no rows yet')

    def column(name: str) -> np.ndarray:
        return np.array([float(row[name]) if row[name] not in ('', None) else math.nan for row in rows])

    steps = column('env_steps')
    if not np.all(np.diff(steps) > 0):
        raise FiguresError(f'{csv_path}: env_steps do not increase row by row')
    return Run(path, steps, {name: column(name) for name in columns})


def load_runs(paths: Sequence[Path], columns: Sequence[str], budget: int, what: str) -> list[Run]:
    if not paths:
        raise FiguresError(f'no {what} runs given')
    runs = [load_run(path, columns) for path in paths]
    for run in runs:
        if run.length < budget:
            raise FiguresError(f'{run.path} is only {run.length:,} environment steps long, shorter than the '
                               f'budget of {budget:,} (train it further or lower the budget)')
    return runs


def step_grid(groups: Sequence[Sequence[Run]], budget: int, points: int) -> np.ndarray:
    """Steps from where every run has logged to the budget: no curve is extrapolated."""
    start = max(run.steps[0] for runs in groups for run in runs)
    return np.linspace(start, budget, points)


def band(runs: Sequence[Run], column: str, grid: np.ndarray) -> dict[str, np.ndarray]:
    """Mean, min and max over the runs of ``column`` interpolated on ``grid``."""
    values = np.array([_interpolate(run, column, grid) for run in runs])
    return {'mean': values.mean(axis=0), 'min': values.min(axis=0), 'max': values.max(axis=0)}


def _interpolate(run: Run, column: str, grid: np.ndarray) -> np.ndarray:
    y = run.columns[column]
    finite = np.isfinite(y)  # an update that finished no episode logs no reward mean
    if not finite.any():
        raise FiguresError(f'{run.path}: {column} has no value')
    return np.interp(grid, run.steps[finite], y[finite])


def write_csv(path: Path, grid: np.ndarray, series: dict[str, dict[str, np.ndarray]],
              constants: Optional[dict[str, float]] = None) -> None:
    with path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        names = [f'{name}_{stat}' for name in series for stat in ('mean', 'min', 'max')]
        writer.writerow(['env_steps', *names, *(constants or {})])
        for index, step in enumerate(grid):
            values = [f'{series[name][stat][index]:.6g}' for name in series for stat in ('mean', 'min', 'max')]
            writer.writerow([int(round(step)), *values, *(f'{value:.6g}' for value in (constants or {}).values())])


def _seeds(runs: Sequence[Run]) -> str:
    return '1 seed' if len(runs) == 1 else f'mean of {len(runs)} seeds'


def plot_reward(path: Path, grid: np.ndarray, curves: dict[str, tuple[list[Run], dict]], to_reward: float,
                to_std: Optional[float], budget: int) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    colours = {'pure PPO': 'tab:blue', 'CoTO-PPO': 'tab:red'}
    for name, (runs, stats) in curves.items():
        ax.plot(grid, stats['mean'], color=colours.get(name), lw=2, label=f'{name} ({_seeds(runs)})')
        if len(runs) > 1:
            ax.fill_between(grid, stats['min'], stats['max'], color=colours.get(name), alpha=0.2, lw=0,
                            label=f'{name}: min-max over seeds')
    ax.axhline(to_reward, color='black', ls='--', lw=1.5, label=f'TO only ({to_reward:.2f})')
    if to_std is not None:
        ax.axhspan(to_reward - to_std, to_reward + to_std, color='grey', alpha=0.12, lw=0, label='TO ± std')
    ax.set_xlim(grid[0], budget)
    ax.set_xlabel(STEPS_LABEL)
    ax.set_ylabel(REWARD_LABEL)
    finish_figure(fig, ax, path, f'Fig. 4: training reward (last 100 episodes) to {budget:,} steps')



def finish_figure(fig, ax, path: Path, title: str, legend_below: bool = False) -> None:
    """Title, grid, legend, tight layout; write the PNG and free the figure (the style of every coto figure).

    ``legend_below`` puts the legend under the axes instead of in their lower right corner, for data that
    reach every corner (error bars).
    """
    import matplotlib.pyplot as plt

    ax.set_title(title)
    ax.grid(alpha=0.3)
    if legend_below:
        ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=8, frameon=False)
    else:
        ax.legend(loc='lower right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_share(path: Path, grid: np.ndarray, runs: list[Run], stats: dict, budget: int) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    ax.plot(grid, 100 * stats['mean'], color='tab:red', lw=2, label=f'CoTO-PPO ({_seeds(runs)})')
    if len(runs) > 1:
        ax.fill_between(grid, 100 * stats['min'], 100 * stats['max'], color='tab:red', alpha=0.2, lw=0,
                        label='min-max over seeds')
    ax.set_xlim(grid[0], budget)
    ax.set_ylim(0, 100)
    ax.set_xlabel(STEPS_LABEL)
    ax.set_ylabel('PPO actions executed (% of steps)')
    finish_figure(fig, ax, path, f'Fig. 5: share of the policy\'s actions picked by the arbiter, to {budget:,} steps')


def make_figures(ppo: Sequence[Path], coto: Sequence[Path], budget: int, to_reward: float,
                 to_std: Optional[float], out: Path, suffix: str = '', grid_points: int = 300) -> dict:
    """Fig. 4 (if any runs) and Fig. 5 (if CoTO runs) for one set of runs; returns what figures.json records."""
    ppo_runs = load_runs(ppo, (REWARD,), budget, 'pure PPO') if ppo else []
    coto_runs = load_runs(coto, (REWARD, SHARE), budget, 'CoTO-PPO') if coto else []
    grid = step_grid([runs for runs in (ppo_runs, coto_runs) if runs], budget, grid_points)
    curves = {name: (runs, band(runs, REWARD, grid))
              for name, runs in (('pure PPO', ppo_runs), ('CoTO-PPO', coto_runs)) if runs}
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    reward_png, reward_csv = out / f'fig4_reward{suffix}.png', out / f'fig4_reward{suffix}.csv'
    plot_reward(reward_png, grid, curves, to_reward, to_std, budget)
    constants = {'to_reward': to_reward, **({'to_std': to_std} if to_std is not None else {})}
    write_csv(reward_csv, grid, {_key(name): stats for name, (_, stats) in curves.items()}, constants)
    files.update({f'fig4{suffix}': str(reward_png), f'fig4{suffix}_csv': str(reward_csv)})
    if coto_runs:
        share = band(coto_runs, SHARE, grid)
        share_png, share_csv = out / f'fig5_policy_share{suffix}.png', out / f'fig5_policy_share{suffix}.csv'
        plot_share(share_png, grid, coto_runs, share, budget)
        write_csv(share_csv, grid, {'coto_policy_share': share})
        files.update({f'fig5{suffix}': str(share_png), f'fig5{suffix}_csv': str(share_csv)})
    record = {'budget': budget, 'grid': [int(round(grid[0])), int(round(grid[-1])), len(grid)], 'files': files,
              'runs': {_key(name): [{'run': str(run.path), 'env_steps': run.length} for run in runs]
                       for name, (runs, _) in curves.items()},
              'final_reward_mean': {_key(name): round(float(stats['mean'][-1]), 4)
                                    for name, (_, stats) in curves.items()}}
    if coto_runs:
        record['final_policy_share_mean'] = round(float(share['mean'][-1]), 4)
    return record


def _key(name: str) -> str:
    return {'pure PPO': 'ppo', 'CoTO-PPO': 'coto'}[name]


def run(args: argparse.Namespace) -> int:
    try:
        if args.budget < 1 or args.long_budget < 1:
            raise FiguresError('--budget and --long-budget must be >= 1')
        if args.grid_points < 2:
            raise FiguresError('--grid-points must be >= 2')
        if not math.isfinite(args.to_reward) or (args.to_std is not None and not args.to_std >= 0):
            raise FiguresError('--to-reward must be finite and --to-std >= 0')
        if not args.ppo or not args.coto:
            raise FiguresError(f"no {'pure PPO (--ppo)' if not args.ppo else 'CoTO-PPO (--coto)'} runs given: "
                               'Fig. 4 compares both, one run directory per seed')
        record = {'to_reward': args.to_reward, 'to_std': args.to_std,
                  'band': 'min-max over seeds', 'reward_column': REWARD,
                  'seeds': make_figures(args.ppo, args.coto, args.budget, args.to_reward, args.to_std, args.out,
                                        grid_points=args.grid_points)}
        if args.long_ppo or args.long_coto:
            record['long'] = make_figures(args.long_ppo, args.long_coto, args.long_budget, args.to_reward,
                                          args.to_std, args.out, suffix='_long', grid_points=args.grid_points)
    except FiguresError as error:
        print(f'coto figures: {error}', file=sys.stderr)
        return 2
    manifest = args.out / 'figures.json'
    manifest.write_text(json.dumps(record, indent=2) + '\n')
    print(json.dumps({'figures': str(manifest), **{key: record[key]['files'] for key in ('seeds', 'long')
                                                    if key in record}}))
    return 0
