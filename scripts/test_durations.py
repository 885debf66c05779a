#!/usr/bin/env python3
"""The slowest tests of a run, from pytest's JUnit XML files (scripts/test.sh writes them to runs/test/).

    python scripts/test_durations.py runs/test/*.xml [--top 25] [--out FILE]

Prints a Markdown table (rank, seconds, tier, test) and the total of the run's test time per tier; with --out
also writes it there. tests/slowest.md is this table for a full `make test` on an idle machine.
"""
from __future__ import annotations

import argparse
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
DECLARES_GRAPH = re.compile(r'^pytestmark = .*pytest\.mark\.graph', re.M)


def tier_of(module: str) -> str:
    """'graph' when the test module declares the graph tier (pytestmark), else 'unit'."""
    path = REPO / f'{module}.py'
    try:
        return 'graph' if DECLARES_GRAPH.search(path.read_text()) else 'unit'
    except OSError:
        return '?'


def read(paths: list[Path]) -> list[tuple[float, str, str]]:
    """(seconds, tier, test id) of every test case in the files."""
    cases = []
    for path in paths:
        for case in ElementTree.parse(path).getroot().iter('testcase'):
            module = case.get('classname', '').replace('.', '/')
            cases.append((float(case.get('time', 0.0)), tier_of(module), f'{module}.py::{case.get("name")}'))
    return cases


def table(cases: list[tuple[float, str, str]], top: int) -> str:
    totals: dict[str, float] = {}
    for seconds, tier, _ in cases:
        totals[tier] = totals.get(tier, 0.0) + seconds
    lines = [f'{len(cases)} tests; test time per tier (set-up and teardown included, summed over workers): '
             + ', '.join(f'{tier} {seconds / 60:.1f} min' for tier, seconds in sorted(totals.items())), '',
             '| # | s | tier | test |', '|---|---|---|---|']
    for rank, (seconds, tier, name) in enumerate(sorted(cases, reverse=True)[:top], start=1):
        lines.append(f'| {rank} | {seconds:.1f} | {tier} | `{name}` |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('xml', nargs='+', type=Path, help="pytest --junitxml files")
    parser.add_argument('--top', type=int, default=25, help='how many of the slowest tests (default 25)')
    parser.add_argument('--out', type=Path, help='also write the table to this file')
    args = parser.parse_args(argv)
    present = [p for p in args.xml if p.is_file()]
    if not present:
        print('test_durations: no JUnit XML file to read', file=sys.stderr)
        return 2
    text = table(read(present), args.top)
    print(text, end='')
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
