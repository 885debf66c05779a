"""The one ``main()`` of every coto node (sim, planner, learner, arbiter, recorder, replay, live view).

Init, build the node, spin, exit cleanly on Ctrl-C / SIGTERM / an external shutdown: exit code 0. A node whose
configuration is refused prints one line naming the problem and exits with 2, never a traceback: the
configuration is the user's to fix. Refused are: a missing or malformed params file, an out-of-range or
ill-typed parameter, a missing or corrupt file the node needs, and a parameter name the node does not have
(``-p real_tim:=true``, ``planer_timeout: 0.05`` in a params file), with the closest valid name.

A node that must finish its work after Ctrl-C or SIGTERM (the recorder takes the messages already delivered,
then finalises its file; the replay prints what it published) asks for ``stop_on_signal_flag``: the signals
then only set a flag, checked between two ``spin_once`` calls, and the context stays up for ``on_stop``. Its
own loop (the replay's timed publishing) is a ``run`` hook, and ``error_exit_code`` turns an exception in the
loop into one line (``recorder: stopping after an error: ...``) and that exit code, ``on_stop`` still run.
"""
from __future__ import annotations

import difflib
import gc
import re
import signal
import sys
import threading
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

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
    renamed = getattr(node, 'renamed_parameters', {})     # old name -> new name, for a one-line hint
    parts = []
    for name in unknown:
        if name in renamed:
            parts.append(f'{name!r} (renamed: it is {renamed[name]!r} now)')
            continue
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


def spin_until(executor: Executor, done: Callable[[], bool]) -> None:
    """Serve ``executor`` until the context is shut down or ``done()``.

    spin_once in a loop, not rclpy.spin(): spin can hang on SIGINT/SIGTERM under load (design.md §5), and a
    stop flag is only seen between two spin_once calls.
    """
    while rclpy.ok() and not done():
        executor.spin_once(timeout_sec=0.1)


def stop_on_signals() -> threading.Event:
    """SIGINT (Ctrl-C, launch) and SIGTERM (docker stop, systemd, kill) only set the returned flag from now on:
    a signal never interrupts a callback (a write), and never shuts the context down."""
    stop_requested = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda _signum, _frame: stop_requested.set())
    return stop_requested


def run_node(program: str, make_node: Callable[[], Node],
             configuration_errors: Sequence[type[BaseException]] = (ValueError, ParameterException),
             args: Optional[list[str]] = None, *,
             make_executor: Callable[[Node], Executor] = lambda node: SingleThreadedExecutor(),
             on_start: Callable[[Node, Executor], None] = lambda node, executor: None,
             finished: Callable[[Node], bool] = lambda node: False,
             on_stop: Callable[[Node, Executor], None] = lambda node, executor: None,
             exit_code: Callable[[Node], int] = lambda node: 0,
             stop_on_signal_flag: bool = False,
             run: Optional[Callable[[Node, Executor, threading.Event], int]] = None,
             error_exit_code: Optional[int] = None) -> int:
    """Run ``make_node()``'s node until it is shut down, or until ``finished(node)``; returns the exit code.

    ``make_executor`` may refuse the node's configuration too (a configuration error: exit 2). ``on_start``
    runs once the node is in its executor, ``on_stop`` before it is destroyed (still in the context when the
    shutdown came from inside, or came as a signal with ``stop_on_signal_flag``), ``exit_code`` gives the
    code of a node that ran.

    ``stop_on_signal_flag``: SIGINT and SIGTERM set a flag (a ``threading.Event``) instead of shutting the
    context down; the loop ends when it is set. ``run(node, executor, stop_requested)``, if given, replaces
    the loop (it ends when it wants, e.g. on that flag); what it returns is the exit code (``exit_code`` is
    asked only if it was cut short by an external shutdown). ``error_exit_code``, if given: an exception in the loop or in ``run`` prints
    ``{program}: stopping after an error: {error!r}`` and makes that the exit code, instead of propagating.
    """
    # Before the node exists: a node that its peers have discovered but that does not spin yet (a collection
    # of the learner's start-up objects outlasts a control period) makes their first requests late.
    freeze_start_up_objects()
    try:
        if stop_on_signal_flag:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        else:
            rclpy.init(args=args)
    except Exception as error:  # noqa: BLE001 - rclpy raises its RCLError for a params file rcl cannot parse
        print(f'{program}: invalid configuration: {init_error(error)}', file=sys.stderr)
        return 2
    stop_requested = stop_on_signals() if stop_on_signal_flag else threading.Event()
    node: Optional[Node] = None
    executor: Optional[Executor] = None
    started = False
    code: Optional[int] = None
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
        try:
            if run is not None:
                code = run(node, executor, stop_requested)
            else:
                spin_until(executor, lambda: stop_requested.is_set() or finished(node))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass                             # an ExternalShutdownException is no error, though an Exception
        except Exception as error:  # noqa: BLE001 - the node asked for one line and on_stop whatever failed
            if error_exit_code is None:
                raise
            code = error_exit_code
            print(f'{program}: stopping after an error: {error!r}', file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if started:
                on_stop(node, executor)      # a hook that needs the executor gone (the arbiter) removes it there
            node.destroy_node()
        rclpy.try_shutdown()
    if not started:
        return 0
    return code if code is not None else exit_code(node)
