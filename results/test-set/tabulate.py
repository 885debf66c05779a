#!/usr/bin/env python3
"""The test-set table: every evaluation in this directory (``<name>/summary.json`` + ``episodes.csv``, written by
``run.sh``), its mean return and, paired on the same 100 test episodes, its difference to pure PPO's 1M policy
alone and to the `progress` TO alone, with 95 % t intervals (coto compare's statistics).

    python results/test-set/tabulate.py [--markdown]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REFERENCES = {'pure PPO 1M alone': 'ppo1m-alone-det', 'progress TO alone': 'to-progress'}


def main(argv=None) -> int:
    from coto_cli.compare import compare, read_returns

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    runs = sorted(p.parent for p in HERE.glob('*/summary.json'))
    header = ['evaluation', 'mean [m]', 'std', 'policy share'] + [f'vs {label}' for label in REFERENCES]
    print('| ' + ' | '.join(header) + ' |')
    print('|' + '---|' * len(header))
    references = {label: read_returns(HERE / name) for label, name in REFERENCES.items() if (HERE / name).is_dir()}
    for run in runs:
        summary = json.loads((run / 'summary.json').read_text())
        returns = read_returns(run)
        share = summary.get('policy_share')
        cells = [f'`{run.name}`', f"{summary['reward_mean']:.2f}", f"{summary['reward_std']:.2f}",
                 '-' if share is None else f'{100 * share:.0f} %']
        for label, name in REFERENCES.items():
            if run.name == name or label not in references:
                cells.append('-')
                continue
            result = compare(returns, references[label])
            cells.append(f"{result['difference_mean']:+.2f} +- {result['difference_ci95']:.2f}")
        print('| ' + ' | '.join(cells) + ' |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
