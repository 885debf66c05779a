#!/usr/bin/env python3
"""Paired comparison of per-episode returns (coto evaluate's episodes.csv files), on the episodes they share.

  python scripts/paired.py A.csv [A2.csv ...] --against B.csv [B2.csv ...]

Several files on one side are several training seeds: per episode, their mean. Prints both means, the mean
paired difference A - B with its 95 % t interval over episodes, and how many episodes A won.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from coto_cli.study_stats import mean_by_episode, paired_difference


def returns(path: Path) -> dict[int, float]:
    with path.open(newline='') as handle:
        return {int(row['seed']): float(row['episode_return']) for row in csv.DictReader(handle)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('files', nargs='+', type=Path)
    parser.add_argument('--against', nargs='+', type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        a = mean_by_episode([returns(p) for p in args.files])
        b = mean_by_episode([returns(p) for p in args.against])
    except (OSError, KeyError, ValueError) as error:
        print(f'paired: {error}', file=sys.stderr)
        return 2
    shared = sorted(set(a) & set(b))
    if len(shared) < 2:
        print('paired: fewer than 2 shared episodes', file=sys.stderr)
        return 2
    difference = paired_difference({k: a[k] for k in shared}, {k: b[k] for k in shared})
    won = sum(a[k] > b[k] for k in shared)
    mean_a = sum(a[k] for k in shared) / len(shared)
    mean_b = sum(b[k] for k in shared) / len(shared)
    print(f'{mean_a:.2f} vs {mean_b:.2f}: {difference.mean:+.2f} +- {difference.half_width:.2f} (95 %, '
          f'{len(shared)} episodes, {won} won)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
