"""The executor a node spins on: one choice, one parameter, for every coto node.

``executor`` is a field of each node's configuration dataclass (:func:`executor_option`), and the node's
``main()`` builds what it names (:func:`node_executor`):

* ``events``: ``rclpy.experimental.EventsExecutor``, the C++ executor: no wait set rebuilt in Python for every
  callback, so a service answered or a message taken costs far less CPU and latency than on the
  SingleThreadedExecutor (a lock-step graph, where every step is a chain of service calls, runs markedly faster;
  ``bench/coto.py`` measures it). It has no guard conditions: a node that must defer work past an answer uses a
  one-shot timer (the planner).
* ``single``: ``rclpy.executors.SingleThreadedExecutor``, rclpy's reference executor.
* ``auto``: ``events`` when this rclpy has it, else ``single``.

rclpy is imported only when an executor is built, so configurations can be checked without it.
"""
from __future__ import annotations

from typing import Any, Optional

from coto_config.options import option

EXECUTORS = ('auto', 'events', 'single')


def executor_option(default: str) -> Any:
    """The ``executor`` field of a node's configuration dataclass, with ``default``."""
    return option(default, "executor of the node: 'events' (rclpy.experimental.EventsExecutor, C++: least CPU "
                           "and latency per callback), 'single' (SingleThreadedExecutor) or 'auto' (events when "
                           "this rclpy has it)", choices=EXECUTORS)


def make_executor(kind: str, context: Optional[Any] = None) -> tuple[Any, str]:
    """The executor ``kind`` names (one of :data:`EXECUTORS`); returns (executor, name actually used)."""
    if kind not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    if kind in ('auto', 'events'):
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            if kind == 'events':
                raise ValueError('executor=events: this rclpy has no rclpy.experimental.EventsExecutor') from None
        else:
            return EventsExecutor(context=context), 'events'
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context), 'single'


def node_executor(node: Any) -> Any:
    """The executor of ``node``'s ``executor_kind`` (its configured ``executor``), for ``run_node``'s
    ``make_executor``; notes the one used as ``node.executor_name`` and logs it."""
    executor, node.executor_name = make_executor(node.executor_kind)
    node.get_logger().info(f'executor: {node.executor_name}')
    return executor
