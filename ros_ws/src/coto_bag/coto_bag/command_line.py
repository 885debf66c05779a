"""The one tail of coto_bag's log-reading commands (``coto report``, ``coto training-audit``): run the analysis,
print its summary lines and, last, its result as one JSON object; exit 0 when the result is ok, 1 when it is
not, 2 with a one-line error (``<command>: <error>`` on stderr) when the log cannot be read."""
from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Callable, Dict, List, Optional

Result = Dict[str, Any]


def print_result(command: str, analyse: Callable[[], Result], summary_lines: Callable[[Result], List[str]],
                 ok: Callable[[Result], Any]) -> int:
    """The exit status of ``command`` after printing what ``analyse()`` found (a FileNotFoundError or
    ValueError from it is the one-line error, status 2)."""
    try:
        result = analyse()
    except (FileNotFoundError, ValueError) as error:
        print(f'{command}: {error}', file=sys.stderr)
        return 2
    for line in summary_lines(result):
        print(line)
    print(json.dumps(result, sort_keys=True), flush=True)
    return 0 if ok(result) else 1


def module_main(prog: str, doc: str, add_arguments: Callable[[argparse.ArgumentParser], None],
                run: Callable[[argparse.Namespace], int], argv: Optional[List[str]] = None) -> int:
    """``python -m <module>``: the module's arguments (its description the first paragraph of ``doc``), run."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split('\n\n')[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
