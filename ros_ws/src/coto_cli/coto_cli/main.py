"""`coto`: one command, one sub-command per job.

Each sub-command lives in the package that owns the work and is imported only when used, so `coto --help`
stays fast and a broken optional dependency only breaks its own sub-command:

  coto evaluate   run 100-trial evaluations of TO, PPO, CoTO-PPO, policy-only (coto_cli.evaluate)
  coto train      train pure PPO or CoTO-PPO in process, with resume (coto_learner / coto_arbiter)
  coto report     numbers and plots from an MCAP log (coto_bag.report)
  coto training-audit  a graph training run's log: every transition learned from, every version served
  coto table1     the paper's Table 1: train both, evaluate five rows, write results/table1.md
  coto figures    the paper's Fig. 4 and 5 (reward and policy share vs steps, over seeds) from training logs
  coto compare    two evaluations of the same episodes, paired: the difference with its 95 % interval
  coto never-worse  CoTO-PPO's snapshots of one run against the TO on the same evaluation episodes
  coto render     one episode of any controller as an animated GIF (chase camera + top-down map)
  coto study      variants x seeds x a step budget on Ray Tune: train, evaluate, tabulate (resumable)
"""
from __future__ import annotations

import argparse
import importlib
import os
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
    'compare': ('coto_cli.compare', 'add_arguments', 'run',
                'two evaluations of the same episodes, paired: means and the difference with its 95 %% interval'),
    'never-worse': ('coto_cli.never_worse', 'add_arguments', 'run',
                    "is CoTO-PPO never worse than the TO? every snapshot of a run against the TO (cached)"),
    'render': ('coto_cli.render', 'add_arguments', 'run',
               'one episode of a controller as an animated GIF: chase camera and top-down map'),
    'study': ('coto_cli.study', 'add_arguments', 'run',
              'a study of variants x seeds x a step budget on Ray Tune: train, evaluate, tabulate (resumable)'),
}


class CommandLineError(Exception):
    """A command line argparse refused: the one line to print, and the exit status (2)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, with what a person at the command line needs: no abbreviations (``--trial`` is not ``--trials``),
    and a refused command line is one line naming the subcommand and, where there is one, the closest valid
    flag or value; ``--help`` still prints everything."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault('allow_abbrev', False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise CommandLineError(f'{self.prog}: {_with_suggestion(self, message)}')


def _with_suggestion(parser: argparse.ArgumentParser, message: str) -> str:
    """argparse's message, with the closest valid flag for an unknown one (``--trails`` -> ``--trials``)."""
    import difflib
    import re

    unknown = re.match(r'unrecognized arguments: (\S+)', message)
    if unknown and unknown.group(1).startswith('--'):
        flag = unknown.group(1).split('=', 1)[0]
        flags = [option for action in parser._actions for option in action.option_strings if option.startswith('--')]
        close = difflib.get_close_matches(flag, flags, n=1, cutoff=0.6)
        if close:
            return f'{message} (did you mean {close[0]}?)'
    invalid = re.match(r"argument (\S+): invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if invalid:
        choices = [choice.strip(" '") for choice in invalid.group(3).split(',')]
        close = difflib.get_close_matches(invalid.group(2), choices, n=1, cutoff=0.5)
        if close:
            return f'{message} (did you mean {close[0]!r}?)'
    return message


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog='coto', description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=OneLineParser)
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


def _unknown_flags(parser: argparse.ArgumentParser, argv: Sequence[str]) -> None:
    """CommandLineError for the first ``--flag`` the subcommand does not have, with the closest valid one, before
    argparse would report a missing required flag instead (or the top-level parser, without the subcommand)."""
    if not argv or argv[0] not in SUBCOMMANDS:
        return
    subparsers = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
    sub = subparsers.choices[argv[0]]
    known = {option for action in sub._actions for option in action.option_strings}
    for token in argv[1:]:
        if token == '--':
            return
        flag = token.split('=', 1)[0]
        if flag.startswith('--') and flag not in known:
            sub.error(f'unrecognized arguments: {token}')


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        _unknown_flags(parser, argv)
        args = parser.parse_args(argv)
    except CommandLineError as error:
        print(error, file=sys.stderr)
        return 2
    if not getattr(args, 'command', None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f'coto {args.command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`coto ... | head`): nothing more to say, and no traceback at exit either.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == '__main__':
    sys.exit(main())
