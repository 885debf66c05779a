#!/usr/bin/env python3
"""Training curves of groups of runs side by side: the running-mean episode return and the policy's share of
executed actions against environment steps, each group's seeds as a mean line with a min-max band.

    python scripts/training_curves.py --group "in process=runs/a-s0,runs/a-s1" \
        --group "graph, K = 2=runs/b-s0/learner,runs/b-s1/learner" [--reference "TO alone=13.21"] \
        [--max-steps 60000] --out fig.png

A run is a directory with a ``progress.csv`` (``coto train``'s run directory, or a learner node's ``out_dir``).
Each group's curves are drawn on the steps every one of its runs reached (a shorter run is not padded). A
reference is a dashed line on the return panel. ``--max-steps`` cuts every run there (runs of different lengths
compared over their common start). Prints one JSON object: per group and run, the steps reached
and the last running-mean return and policy share.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np


def read_run(directory: Path, max_steps: float = math.inf) -> dict[str, np.ndarray]:
    path = directory / 'progress.csv'
    if not path.is_file():
        raise SystemExit(f'training_curves: {path}: no progress.csv (a run directory or a learner out_dir)')
    with path.open(newline='') as f:
        rows = list(csv.DictReader(f))
    rows = [r for r in rows if float(r['env_steps']) <= max_steps]
    if not rows:
        limit = f' up to {max_steps:g} steps' if math.isfinite(max_steps) else ''
        raise SystemExit(f'training_curves: {path} has no rows{limit}')

    def column(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r.get(name, '') != '' else math.nan for r in rows])
    return {'steps': column('env_steps'), 'return': column('ep_reward_mean_100'),
            'policy_share': column('policy_share')}


def parse_group(text: str) -> tuple[str, list[Path]]:
    label, sep, runs = text.rpartition('=')
    if not sep or not label or not runs:
        raise argparse.ArgumentTypeError(f"a group is LABEL=RUN[,RUN...], not '{text}'")
    return label, [Path(r) for r in runs.split(',') if r]


def parse_reference(text: str) -> tuple[str, float]:
    label, sep, value = text.rpartition('=')
    try:
        return label, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a reference is LABEL=METRES, not '{text}'") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--group', type=parse_group, action='append', required=True, help='LABEL=RUN[,RUN...]')
    parser.add_argument('--reference', type=parse_reference, action='append', default=[], help='LABEL=METRES')
    parser.add_argument('--title', default='CoTO-PPO training')
    parser.add_argument('--max-steps', type=float, default=math.inf, help='plot only the updates up to this step')
    parser.add_argument('--out', required=True, help='PNG to write')
    args = parser.parse_args(argv)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5.0), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    colours = ['tab:blue', 'tab:orange', 'tab:green', 'tab:red', 'tab:purple']
    summary = {}
    for (label, runs), colour in zip(args.group, colours):
        data = [read_run(run, args.max_steps) for run in runs]
        reached = min(d['steps'][-1] for d in data)
        grid = np.linspace(max(d['steps'][0] for d in data), reached, 200)
        summary[label] = {str(run): {'steps': int(d['steps'][-1]), 'return_running_mean': float(d['return'][-1]),
                                     'policy_share': float(d['policy_share'][-1])} for run, d in zip(runs, data)}
        for ax, key, factor in ((axes[0], 'return', 1.0), (axes[1], 'policy_share', 100.0)):
            curves = np.array([np.interp(grid, d['steps'], d[key]) * factor for d in data])
            ax.plot(grid, curves.mean(axis=0), color=colour, lw=2, label=f'{label} (mean of {len(runs)} seeds)')
            ax.fill_between(grid, curves.min(axis=0), curves.max(axis=0), color=colour, alpha=0.2, lw=0,
                            label=f'{label}: min-max over seeds')
    for label, value in args.reference:
        axes[0].axhline(value, ls='--', color='black', lw=1.2, label=label)
    axes[0].set_ylabel('episode return, running mean of 100 [m]')
    axes[0].set_title('training episodes (stochastic policy candidate)')
    axes[1].set_ylabel("policy's share of executed actions [%]")
    axes[1].set_title('policy share per update')
    for ax in axes:
        ax.set_xlabel('environment steps')
        ax.grid(alpha=0.3)
    # One legend for both panels (the same groups), below them, where it hides no curve.
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc='outside lower center', ncol=min(3, len(labels)))
    fig.suptitle(args.title)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(json.dumps({'figure': str(out), 'groups': summary}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
