"""`coto compare`: two evaluations of the same episodes, paired.

Each side is what `coto evaluate --out DIR` wrote (the directory, or its ``episodes.csv``). The comparison is
paired on the episode seeds both evaluated (pairing removes the episodes' own difficulty), so both sides must
hold the same seeds unless ``--common`` asks for the seeds they share. It prints each side's mean return and
the mean per-episode difference (first minus second) with its two-sided 95 % Student-t interval, and one JSON
line for scripts::

    coto compare runs/eval/best runs/eval/ppo-alone
    coto compare A/episodes.csv B/episodes.csv --episodes 50 --metric episode_return
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Dict, Optional, Sequence

from coto_cli.study_stats import CONFIDENCE, mean_interval, paired_difference


class CompareError(ValueError):
    """An evaluation that cannot be compared: the one line to print."""


def episodes_csv(path: Path) -> Path:
    """The ``episodes.csv`` of an evaluation directory, or the file itself."""
    path = Path(path)
    candidate = path / 'episodes.csv' if path.is_dir() else path
    if not candidate.is_file():
        raise CompareError(f'{path}: no episodes.csv (give a `coto evaluate --out` directory or its episodes.csv)')
    return candidate


def read_returns(path: Path, metric: str = 'episode_return') -> Dict[int, float]:
    """Episode seed -> ``metric`` from one evaluation's episodes.csv."""
    csv_path = episodes_csv(path)
    with csv_path.open(newline='') as handle:
        reader = csv.DictReader(handle)
        fields = reader.fieldnames or []
        for needed in ('seed', metric):
            if needed not in fields:
                raise CompareError(f'{csv_path}: no column {needed!r} (columns: {", ".join(fields)})')
        values: Dict[int, float] = {}
        for line, row in enumerate(reader, start=2):
            try:
                seed, value = int(row['seed']), float(row[metric])
            except (TypeError, ValueError):
                raise CompareError(f'{csv_path}:{line}: seed {row.get("seed")!r} / {metric} '
                                   f'{row.get(metric)!r} is not a number') from None
            if seed in values:
                raise CompareError(f'{csv_path}:{line}: seed {seed} appears twice')
            values[seed] = value
    if not values:
        raise CompareError(f'{csv_path}: no episodes')
    return values


def compare(first: Dict[int, float], second: Dict[int, float], episodes: Optional[int] = None,
            common: bool = False) -> dict:
    """Both sides' means and the paired difference on the same seeds (the first ``episodes`` of them)."""
    seeds = sorted(set(first) & set(second))
    if not common and set(first) != set(second):
        only = len(set(first) ^ set(second))
        raise CompareError(f'the two evaluations hold different episodes ({only} seeds in one only); '
                           'pass --common to compare the seeds both hold')
    if not seeds:
        raise CompareError('the two evaluations share no episode seed')
    if episodes is not None:
        if episodes > len(seeds):
            raise CompareError(f'--episodes {episodes}: the evaluations share only {len(seeds)} episodes')
        seeds = seeds[:episodes]
    a = {s: first[s] for s in seeds}
    b = {s: second[s] for s in seeds}
    difference = paired_difference(a, b)
    return {'episodes': len(seeds), 'seeds': f'{seeds[0]}..{seeds[-1]}' if len(seeds) > 1 else str(seeds[0]),
            'first_mean': mean_interval(a.values()).mean, 'second_mean': mean_interval(b.values()).mean,
            'difference_mean': difference.mean, 'difference_ci95': difference.half_width,
            'confidence': CONFIDENCE,
            'first_wins': sum(a[s] > b[s] for s in seeds), 'second_wins': sum(a[s] < b[s] for s in seeds),
            'excludes_zero': bool(difference.n >= 2 and not math.isnan(difference.half_width)
                                  and (difference.low > 0 or difference.high < 0))}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('first', type=Path, help='an evaluation: `coto evaluate --out` directory or episodes.csv')
    parser.add_argument('second', type=Path, help='the evaluation it is compared with (the reference)')
    parser.add_argument('--metric', default='episode_return',
                        help='the episodes.csv column to compare (default: episode_return, metres)')
    parser.add_argument('--episodes', type=int, default=None, metavar='N',
                        help='compare the first N shared episode seeds only (default: all)')
    parser.add_argument('--common', action='store_true',
                        help='compare the seeds both evaluations hold instead of refusing different episode sets')


def run(args: argparse.Namespace) -> int:
    try:
        if args.episodes is not None and args.episodes < 2:
            raise CompareError(f'--episodes {args.episodes}: a paired interval needs at least 2 episodes')
        result = compare(read_returns(args.first, args.metric), read_returns(args.second, args.metric),
                         args.episodes, args.common)
    except (CompareError, OSError) as error:
        print(f'coto compare: {error}', file=sys.stderr)
        return 2
    print(f'{result["episodes"]} paired episodes (seeds {result["seeds"]}), {args.metric}:')
    print(f'  first   {args.first}: {result["first_mean"]:.3f}')
    print(f'  second  {args.second}: {result["second_mean"]:.3f}')
    verdict = ('the interval excludes 0' if result['excludes_zero'] else 'the interval includes 0')
    print(f'  first - second: {result["difference_mean"]:+.3f} +- {result["difference_ci95"]:.3f} '
          f'(95 % t interval; {verdict}; first better on {result["first_wins"]}, '
          f'second on {result["second_wins"]})')
    print(json.dumps({'first': str(args.first), 'second': str(args.second), 'metric': args.metric, **result}))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='coto compare', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


__all__ = ['CompareError', 'compare', 'read_returns', 'episodes_csv', 'add_arguments', 'run', 'main']
