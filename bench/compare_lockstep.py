#!/usr/bin/env python3
"""Compare lock-step graph throughput of two code versions from interleaved ``bench/coto.py`` runs.

Input: a JSON-lines file, one ``bench/coto.py`` output object per run, each with ``run`` (a name) and ``code``
(which version it measured) added. Per round, the lock-step graph's steps/s over the in-process loop's of the same
round; the two versions compared by the medians of those per-round ratios (and of the graph's steps/s), with a
bootstrap 95 % interval of the difference (10,000 resamples, seed 0) and a one-sided Mann-Whitney test (normal
approximation). The machine is shared and noisy: only runs interleaved in one sitting mean anything.

    python bench/compare_lockstep.py [RUNS.jsonl] [--baseline HEAD]

The default input is a committed comparison, ``DEFAULT_RUNS``; ``results/archive/README.md`` lists the others.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

DEFAULT_RUNS = 'results/archive/bench-lockstep-head-start-after-a-to-win/lockstep-runs.jsonl'


def mann_whitney_greater(x: np.ndarray, y: np.ndarray) -> float:
    """One-sided p-value that ``x`` tends to exceed ``y`` (normal approximation, ties averaged)."""
    values = np.concatenate([x, y])
    ranks = values.argsort().argsort() + 1.0
    for value in np.unique(values):
        tied = values == value
        ranks[tied] = ranks[tied].mean()
    u = ranks[:x.size].sum() - x.size * (x.size + 1) / 2
    mean, sd = x.size * y.size / 2, math.sqrt(x.size * y.size * (x.size + y.size + 1) / 12)
    return 0.5 * math.erfc((u - mean) / sd / math.sqrt(2))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('runs', nargs='?', default=DEFAULT_RUNS,
                        help='JSON lines: bench/coto.py outputs with "run" and "code" added (default: %(default)s)')
    parser.add_argument('--baseline', default='HEAD',
                        help='the "code" label of the version compared against (default: %(default)s)')
    args = parser.parse_args(argv)
    groups: dict[str, dict[str, list]] = {}
    with open(args.runs) as lines:
        for line in lines:
            result = json.loads(line)
            graph = result['graph'][0]
            in_process = result['in_process']['coto_steps_per_s_by_round']
            group = groups.setdefault(result['code'], {'ratios': [], 'graph': [], 'runs': []})
            group['ratios'] += [g / p for g, p in zip(graph['steps_per_s_by_round'], in_process)]
            group['graph'] += graph['steps_per_s_by_round']
            group['runs'].append((result['run'], graph['steps_per_s'], graph['vs_in_process'],
                                  result['in_process']['coto_steps_per_s'], graph['plan_rtt_ms'], graph['act_rtt_ms'],
                                  graph['simulate_rtt_ms'], graph['decision_ms'], result['in_process']['rounds']))
    if args.baseline not in groups:
        print(f'compare_lockstep: no run has code {args.baseline!r} (codes: {", ".join(groups)})', file=sys.stderr)
        return 2
    for code, group in groups.items():
        print(f'{code}: {len(group["runs"])} runs, {len(group["ratios"])} rounds')
        print('    run       graph steps/s  vs in-proc  in-proc steps/s  plan / act / simulate rtt p50 [ms]  '
              'decide [ms]  rounds')
        for run in group['runs']:
            print(f'    {run[0]:10s} {run[1]:8.1f} {run[2]:11.2f} {run[3]:12.1f}       {run[4]:5.2f} / {run[5]:.2f} / '
                  f'{run[6]:.2f}           {run[7]:6.2f}      {run[8]}')
        print(f'  per round: ratio median {np.median(group["ratios"]):.3f}, graph steps/s median '
              f'{np.median(group["graph"]):.1f}; median of the runs\' medians '
              f'{np.median([run[2] for run in group["runs"]]):.3f}')
    rng = np.random.default_rng(0)
    base_ratios, base_graph = np.array(groups[args.baseline]['ratios']), np.array(groups[args.baseline]['graph'])
    for code, group in groups.items():
        if code == args.baseline:
            continue
        ratios, graph = np.array(group['ratios']), np.array(group['graph'])
        boot = [np.median(rng.choice(ratios, ratios.size)) - np.median(rng.choice(base_ratios, base_ratios.size))
                for _ in range(10_000)]
        low, high = np.percentile(boot, [2.5, 97.5])
        print(f'{code} vs {args.baseline}: per-round ratio median {np.median(ratios) - np.median(base_ratios):+.3f} '
              f'(bootstrap 95 % [{low:+.3f}, {high:+.3f}]), Mann-Whitney one-sided p '
              f'{mann_whitney_greater(ratios, base_ratios):.3f}')
        boot = [np.median(rng.choice(graph, graph.size)) / np.median(rng.choice(base_graph, base_graph.size))
                for _ in range(10_000)]
        low, high = np.percentile(boot, [2.5, 97.5])
        print(f'{code} vs {args.baseline}: graph steps/s median x{np.median(graph) / np.median(base_graph):.3f} '
              f'(bootstrap 95 % [{low:.3f}, {high:.3f}]), Mann-Whitney one-sided p '
              f'{mann_whitney_greater(graph, base_graph):.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
