"""The one tail of the commands that print one JSON result (``coto report``, ``coto training-audit``, ``coto
evaluate``, ``coto render``): run the work, print its summary lines and, last, its result as one JSON object; exit
0 when the result is ok, 1 when it is not, 2 with a one-line error (``<command>: <error>`` on stderr) for input
that cannot be used (a ValueError, or an OSError: a log or file that cannot be read or written).

And the parts the log-reading commands share: their ``log`` argument and the first line of their summary."""
from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Callable, Dict, List, Optional

Result = Dict[str, Any]


def print_result(command: str, analyse: Callable[[], Result], summary_lines: Callable[[Result], List[str]],
                 ok: Callable[[Result], Any]) -> int:
    """The exit status of ``command`` after printing what ``analyse()`` found (a ValueError or OSError from it is
    the one-line error, status 2)."""
    try:
        result = analyse()
    except (OSError, ValueError) as error:
        print(f'{command}: {error}', file=sys.stderr)
        return 2
    for line in summary_lines(result):
        print(line)
    print(json.dumps(result, sort_keys=True), flush=True)
    return 0 if ok(result) else 1


def print_json_result(command: str, work: Callable[[], Result]) -> int:
    """:func:`print_result` of a command whose whole output is its JSON line: 0 once ``work()`` is done, 2 (one
    line on stderr) when it refused its input."""
    return print_result(command, work, lambda _result: [], lambda _result: True)


def add_log_argument(parser: argparse.ArgumentParser, what: str = 'recorded log') -> None:
    """The positional ``log`` of a log-reading command (``what`` says which recording it wants)."""
    parser.add_argument('log', help=f'{what}: an .mcap file or a rosbag2 bag directory')


def log_heading(result: Result) -> str:
    """The first summary line of a log's analysis: which log (``result['log']``), and, for one that was not
    finalised (``result['finalized']`` false: cut by a crash), that it was read up to its last complete chunk."""
    return f"log {result['log']}" + ('' if result['finalized'] else
                                     ' (not finalised: read up to its last complete chunk)')


def module_main(prog: str, doc: str, add_arguments: Callable[[argparse.ArgumentParser], None],
                run: Callable[[argparse.Namespace], int], argv: Optional[List[str]] = None) -> int:
    """``python -m <module>``: the module's arguments (its description the first paragraph of ``doc``), run."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split('\n\n')[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
