#!/usr/bin/env python3
"""A picture of paired comparisons: each controller's mean return minus a reference's, on the same episodes,
with its 95 % t interval over episodes (the numbers scripts/paired.py prints), one row per controller.

  python scripts/paired_plot.py --reference "pure PPO 1M=ref.csv" \\
      --compare "CoTO-PPO, horizon=s0.csv,s1.csv,s2.csv" --compare "TO alone=to.csv" --out figure.png

Several files for one controller are several training seeds: per episode, their mean.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from coto_cli.study_stats import mean_by_episode, paired_difference

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paired import returns  # noqa: E402


def labelled_files(text: str) -> tuple[str, list[Path]]:
    label, sep, files = text.partition('=')
    if not sep or not label.strip() or not files.strip():
        raise argparse.ArgumentTypeError(f'expected "LABEL=FILE[,FILE...]", got {text!r}')
    return label.strip(), [Path(f) for f in files.split(',')]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--reference', type=labelled_files, required=True)
    parser.add_argument('--compare', type=labelled_files, action='append', required=True)
    parser.add_argument('--title', default='')
    parser.add_argument('--out', type=Path, required=True)
    args = parser.parse_args(argv)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    try:
        reference_label, reference_files = args.reference
        reference = mean_by_episode([returns(p) for p in reference_files])
        rows = []
        for label, files in args.compare:
            values = mean_by_episode([returns(p) for p in files])
            shared = sorted(set(values) & set(reference))
            if len(shared) < 2:
                raise ValueError(f'{label}: fewer than 2 episodes shared with the reference')
            difference = paired_difference({k: values[k] for k in shared}, {k: reference[k] for k in shared})
            seeds = f'{len(files)} seed{"s" if len(files) > 1 else ""}, ' if len(files) > 1 else ''
            rows.append((f'{label}\n({seeds}{len(shared)} episodes)', difference.mean, difference.half_width))
    except (OSError, KeyError, ValueError) as error:
        print(f'paired_plot: {error}', file=sys.stderr)
        return 2
    figure, axes = plt.subplots(figsize=(9.5, 0.75 * len(rows) + 1.8))
    positions = list(range(len(rows)))[::-1]
    for y, (_, mean, half) in zip(positions, rows):
        colour = 'tab:green' if mean - half > 0 else 'tab:red' if mean + half < 0 else 'tab:gray'
        axes.errorbar(mean, y, xerr=half, fmt='o', color=colour, capsize=4)
        axes.annotate(f'{mean:+.2f} ± {half:.2f}', (mean, y), textcoords='offset points', xytext=(0, 8),
                      ha='center', fontsize=8)
    axes.axvline(0.0, color='black', linewidth=0.8)
    axes.set_yticks(positions, [r[0] for r in rows], fontsize=8)
    axes.set_ylim(-0.7, len(rows) - 0.3)
    axes.set_xlabel(f'mean return minus {reference_label} [m]\n(paired on the same episodes, 95 % interval)')
    axes.grid(axis='x', alpha=0.3)
    if args.title:
        import textwrap
        axes.set_title('\n'.join(textwrap.wrap(args.title, 80)), fontsize=10)
    figure.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
