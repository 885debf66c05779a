"""``coto report LOG.mcap``: turn a recorded coto graph into numbers and PNG plots (no rclpy needed).

What is read, and how topics are grouped and put on a time axis: :mod:`coto_bag.report_data`. The plots:
:mod:`coto_bag.report_plots`. This module is the command: :func:`report` returns the numbers as a dict and writes
``path.png`` (the car's path with the flags), ``reward.png`` (reward over time), ``choices.png`` (who chose each
step) and, for a log whose arbiter compared on the horizon (its decisions carry both candidates' continued
paths), ``continuations.png`` (a few of those decisions: the car, both continued paths, the flag, the winner).
:func:`add_report_arguments` and :func:`run_report` give the ``coto report`` subcommand; its last printed line is
one JSON object.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path
from typing import List, Optional

import numpy as np

from coto_bag.command_line import add_log_argument, log_heading, module_main, print_result
# Re-exported: the names ``coto_bag.report`` has always offered (the message types, the grouping, the percentiles,
# the gid tests find the episode marks by).
from coto_bag.report_data import (DECISION, EPISODE_SUMMARY, GOAL, MODE_COTO, ODOMETRY, ROLE_OF_TYPE,  # noqa: F401
                                  SOURCE_FALLBACK, SOURCE_NAMES, SOURCE_RL, SOURCE_TO, STEP_FEEDBACK, group_figures,
                                  group_topics, json_safe, percentiles_ms, read_log, share)
from coto_bag.report_plots import EPISODE_MARK_GID, PATH_BREAK_M, report_plots  # noqa: F401


def report_figures(path) -> dict:
    """The report's matplotlib Figures of a log, ``{'path', 'reward', 'choices'(, 'continuations'): Figure}``,
    not saved (``continuations`` only for a log with horizon decisions that hold continuations)."""
    _reader, groups = read_log(path)
    return report_plots([groups[name] for name in sorted(groups)]) if groups else {}


def report(path, out_dir=None, plots: bool = True) -> dict:
    """Figures of a coto log (an .mcap file or a bag directory); PNGs go to ``out_dir`` (default: next to the
    log, ``<log>_report/``). Raises FileNotFoundError / ValueError for a missing or non-MCAP log."""
    reader, groups = read_log(path)
    figures = {name: group_figures(group) for name, group in groups.items()}
    all_decisions = [d for g in groups.values() for d in g.decisions]
    all_episodes = [e for f in figures.values() for e in f['episodes']]
    complete_returns = [e['return'] for e in all_episodes if e['complete'] and e['return'] is not None]
    winners = Counter()
    for f in figures.values():
        winners.update(f['winners'])
    result = {
        'log': str(reader.path),
        'finalized': reader.finalized,
        'truncated': reader.truncated,
        'message_counts': dict(sorted(reader.message_counts().items())),
        'groups': figures,
        'episodes': len(all_episodes),
        'complete_episodes': len(complete_returns),
        'mean_return': float(np.mean(complete_returns)) if complete_returns else None,
        'policy_share': share(winners.get('rl', 0), sum(winners.values())),
        'planner_solve_time_ms': percentiles_ms(d.timings['planner_solve_time'] for d in all_decisions),
        'decision_latency_ms': percentiles_ms(d.timings['decision_latency'] for d in all_decisions),
        'arbitration_violations': sum(f['arbitration_violations'] for f in figures.values()),
        'horizon_decisions': sum(f['horizon_decisions'] for f in figures.values()),
        'plots': {},
    }
    if plots and groups:
        out = Path(out_dir) if out_dir is not None else default_out_dir(reader.path, Path(path))
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f'cannot write the plots to {out}: {error.strerror} (--out must be a directory '
                             'that can be created)') from None
        for kind, figure in report_plots([groups[name] for name in sorted(groups)]).items():
            target = out / f'{kind}.png'
            figure.savefig(target, dpi=110)
            result['plots'][kind] = str(target)
    return json_safe(result)


def default_out_dir(mcap_path: Path, given: Path) -> Path:
    if given.is_dir():
        return given / 'report'
    return mcap_path.with_name(mcap_path.stem + '_report')


def _fmt(value, spec: str = '.3f', missing: str = '-') -> str:
    return missing if value is None else format(value, spec)


def summary_lines(figures: dict) -> List[str]:
    """Human-readable lines of :func:`report`'s result."""
    lines = [log_heading(figures)]
    if not figures['groups']:
        lines.append('no coto topics (StepFeedback, Decision, EpisodeSummary, Odometry) in this log')
    for name, group in figures['groups'].items():
        lines.append(f"group {name}: {group['steps']} steps, {group['decisions']} decisions, "
                     f"topics {', '.join(f'{r}={t}' for r, t in group['topics'].items())}")
        lines.append('  episode    return  steps  goals  policy_share  complete')
        for e in group['episodes']:
            lines.append(f"  {e['episode']:>7}  {_fmt(e['return'], '8.3f'):>8}  {_fmt(e['steps'], 'd'):>5}  "
                         f"{_fmt(e['goals_reached'], 'd'):>5}  {_fmt(e['policy_share'], '12.3f'):>12}  "
                         f"{'yes' if e['complete'] else 'no':>8}")
        for key, label in (('planner_solve_time_ms', 'planner solve time'),
                           ('decision_latency_ms', 'decision latency')):
            p = group[key]
            if p['count']:
                lines.append(f"  {label} [ms]: p50 {p['p50']:.3f}  p90 {p['p90']:.3f}  p99 {p['p99']:.3f}  "
                             f"max {p['max']:.3f}  (n={p['count']})")
        if group['horizon_decisions']:
            lines.append(f"  horizon comparison: {group['horizon_decisions']} decisions, "
                         f"{group['horizon_decisions_with_continuations']} with both continued paths")
        degraded = {k: v for k, v in group['degraded'].items() if v}
        if degraded:
            lines.append(f"  degraded steps: {degraded}")
        if group['arbitration_violations']:
            lines.append(f"  WARNING: {group['arbitration_violations']} steps executed the worse candidate")
    lines.append(f"episodes {figures['episodes']} ({figures['complete_episodes']} complete), mean return "
                 f"{_fmt(figures['mean_return'])}, policy share {_fmt(figures['policy_share'])}")
    lines += [f'plot {kind}: {target}' for kind, target in figures['plots'].items()]
    return lines


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``coto report`` (and of ``python -m coto_bag.report``)."""
    add_log_argument(parser)
    parser.add_argument('--out', default=None, help='directory for the PNG plots (default: <log>_report/)')
    parser.add_argument('--no-plots', action='store_true', help='print the figures only')


def run_report(args: argparse.Namespace) -> int:
    """Print the report; the last line is one JSON object. 0 = done, 1 = no coto data in the log, 2 = bad log."""
    return print_result('report', lambda: report(args.log, args.out, plots=not args.no_plots), summary_lines,
                        lambda figures: figures['groups'])


def main(argv: Optional[List[str]] = None) -> int:
    return module_main('python -m coto_bag.report', __doc__, add_report_arguments, run_report, argv)


if __name__ == '__main__':
    sys.exit(main())
