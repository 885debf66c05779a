"""`coto`: one command, one sub-command per job.

Each sub-command lives in the package that owns the work and is imported only when used, so `coto --help`
stays fast and a broken optional dependency only breaks its own sub-command:

  coto evaluate   run 100-trial evaluations of TO, PPO, CoTO-PPO, policy-only (coto_cli.evaluate)
  coto train      train pure PPO or CoTO-PPO in process, with resume (coto_learner / coto_arbiter)
  coto report     numbers and plots from an MCAP log (coto_bag.report)
  coto training-audit  a graph training run's log: every transition learned from, every version served
  coto table1     the paper's Table 1: train both, evaluate five rows, write results/table1.md
  coto figures    the paper's Fig. 4 and 5 (reward and policy share vs steps, over seeds) from training logs
  coto never-worse  CoTO-PPO's snapshots of one run against the TO on the same evaluation episodes
  coto render     one episode of any controller as an animated GIF (chase camera + top-down map)
  coto study      variants x seeds x a step budget on Ray Tune: train, evaluate, tabulate (resumable)
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable, Sequence

# name -> (module, function that adds arguments, function that runs, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str, str, str]] = {
    'evaluate': ('coto_cli.evaluate', 'add_arguments', 'run',
                 'evaluate a controller on CarFlagRun over held-out seeds'),
    'train': ('coto_cli.train', 'add_arguments', 'run',
              'train pure PPO or CoTO-PPO in process (resumable)'),
    'report': ('coto_bag.report', 'add_report_arguments', 'run_report',
               'per-episode numbers and PNG plots from a coto MCAP log'),
    'training-audit': ('coto_bag.training_audit', 'add_arguments', 'run',
                       "a graph training run's recording: every transition learned from, every policy version "
                       'served (coto_bag.training_audit)'),
    'table1': ('coto_cli.table1', 'add_arguments', 'run',
               "the paper's Table 1 from our own training runs and evaluations (resumable)"),
    'figures': ('coto_cli.figures', 'add_arguments', 'run',
                "the paper's Fig. 4 and 5 from training logs: reward and policy share vs steps over seeds"),
    'never-worse': ('coto_cli.never_worse', 'add_arguments', 'run',
                    "is CoTO-PPO never worse than the TO? every snapshot of a run against the TO (cached)"),
    'render': ('coto_cli.render', 'add_arguments', 'run',
               'one episode of a controller as an animated GIF: chase camera and top-down map'),
    'study': ('coto_cli.study', 'add_arguments', 'run',
              'a study of variants x seeds x a step budget on Ray Tune: train, evaluate, tabulate (resumable)'),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='coto', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (module_name, add_name, run_name, help_text) in SUBCOMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        try:
            module = importlib.import_module(module_name)
        except ImportError as error:
            # Keep the other sub-commands usable; say precisely what is missing when this one is asked for.
            sub.set_defaults(_run=_unavailable(name, module_name, error))
            continue
        getattr(module, add_name)(sub)
        sub.set_defaults(_run=getattr(module, run_name))
    return parser


def _unavailable(name: str, module_name: str, error: ImportError) -> Callable[[argparse.Namespace], int]:
    def run(_args: argparse.Namespace) -> int:
        print(f"coto {name}: cannot import {module_name}: {error}. Run 'make setup' and 'source setup.bash'.",
              file=sys.stderr)
        return 2
    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, 'command', None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f'coto {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
