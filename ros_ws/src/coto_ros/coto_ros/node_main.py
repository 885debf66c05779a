"""The one ``main()`` of every coto node (sim, planner, learner, arbiter).

Init, build the node, spin, exit cleanly on Ctrl-C / SIGTERM / an external shutdown: exit code 0. A node whose
configuration is refused prints one line naming the problem and exits with 2, never a traceback: the
configuration is the user's to fix. Refused are: a missing or malformed params file, an out-of-range or
ill-typed parameter, a missing or corrupt file the node needs, and a parameter name the node does not have
(``-p real_tim:=true``, ``planer_timeout: 0.05`` in a params file), with the closest valid name.
"""
from __future__ import annotations

import difflib
import gc
import re
import sys
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

#: Parameters rclpy itself may take for a node without the node declaring them.
IMPLICIT_PARAMETER_PREFIXES = ('qos_overrides.',)


def unknown_parameters(node: Node) -> list[str]:
    """The parameter names given to ``node`` (command line, params file) that it did not declare, sorted."""
    given = getattr(node, '_parameter_overrides', {}) or {}   # rclpy keeps them there; no public accessor
    return sorted(name for name in given
                  if not node.has_parameter(name) and not name.startswith(IMPLICIT_PARAMETER_PREFIXES))


def refuse_unknown_parameters(node: Node) -> None:
    """ValueError naming every parameter given to ``node`` that it does not have, and the closest valid one."""
    unknown = unknown_parameters(node)
    if not unknown:
        return
    declared = sorted(getattr(node, '_parameters', {}))
    parts = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
        parts.append(f'{name!r}' + (f' (did you mean {close[0]!r}?)' if close else ''))
    raise ValueError(f"node '{node.get_name()}' has no parameter {', '.join(parts)}")


def init_error(error: BaseException) -> str:
    """One line for an ``rclpy.init`` failure: the params file part of rcl's message, without its traceback."""
    text = ' '.join(str(error).split())
    text = re.sub(r', at /\S+:\d+', '', text)          # rcl's source locations
    for marker in ("Couldn't parse params file", 'parse params file', 'params file'):
        at = text.find(marker)
        if at >= 0:
            return text[at:]
    return text


def freeze_start_up_objects() -> None:
    """Move every object alive now (the imports: our modules, rclpy, torch, CasADi, PyBullet - by far the
    most) out of the cyclic garbage collector's reach.

    Python's full collections walk every tracked object, and with torch imported one can last longer than a
    control period, at a moment nobody chooses - a missed control period (docs/design.md, section 6, has one
    machine's figures). Imported modules live as long as the process, so nothing is lost by never scanning
    them again; what is allocated afterwards (the node included) is collected as usual, and a full collection
    then walks only those few objects.
    """
    gc.collect()
    gc.freeze()


def run_node(program: str, make_node: Callable[[], Node],
             configuration_errors: Sequence[type[BaseException]] = (ValueError, ParameterException),
             args: Optional[list[str]] = None, *,
             make_executor: Callable[[Node], Executor] = lambda node: SingleThreadedExecutor(),
             on_start: Callable[[Node, Executor], None] = lambda node, executor: None,
             finished: Callable[[Node], bool] = lambda node: False,
             on_stop: Callable[[Node, Executor], None] = lambda node, executor: None,
             exit_code: Callable[[Node], int] = lambda node: 0) -> int:
    """Run ``make_node()``'s node until it is shut down, or until ``finished(node)``; returns the exit code.

    ``make_executor`` may refuse the node's configuration too (a configuration error: exit 2). ``on_start``
    runs once the node is in its executor, ``on_stop`` before it is destroyed (still in the context when the
    shutdown came from inside), ``exit_code`` gives the code of a node that ran.
    """
    # Before the node exists: a node that its peers have discovered but that does not spin yet (a collection
    # of the learner's start-up objects outlasts a control period) makes their first requests late.
    freeze_start_up_objects()
    try:
        rclpy.init(args=args)
    except Exception as error:  # noqa: BLE001 - rclpy raises its RCLError for a params file rcl cannot parse
        print(f'{program}: invalid configuration: {init_error(error)}', file=sys.stderr)
        return 2
    node: Optional[Node] = None
    executor: Optional[Executor] = None
    started = False
    try:
        try:
            node = make_node()
            refuse_unknown_parameters(node)
            executor = make_executor(node)
        except tuple(configuration_errors) as error:
            print(f'{program}: invalid configuration: {error}', file=sys.stderr)
            return 2
        executor.add_node(node)
        on_start(node, executor)
        started = True
        # spin_once in a loop, not rclpy.spin(): spin can hang on SIGINT/SIGTERM under load (design.md §5).
        while rclpy.ok() and not finished(node):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if started:
                on_stop(node, executor)      # a hook that needs the executor gone (the arbiter) removes it there
            node.destroy_node()
        rclpy.try_shutdown()
    return exit_code(node) if started else 0
