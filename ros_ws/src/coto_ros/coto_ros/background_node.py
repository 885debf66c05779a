"""A node that spins in a background thread, in an rclpy context of its own.

What a test, a benchmark or a notebook uses to talk to a running graph while its own thread does something
else (waits on a condition, drives a loop, measures): the executor spins in a daemon thread, the caller's
thread stays free. A context of its own means ``close()`` shuts down exactly this node, never the caller's
default context or another probe's.

    probe = BackgroundNode('probe', namespace='/g0', executor='multi', num_threads=2)
    probe.node.create_subscription(...)
    ...
    probe.close()

The nodes of the graph (sim, planner, learner, arbiter) spin in their main thread (``coto_ros.node_main``);
this is for the other side of their topics and services.
"""

from __future__ import annotations

import threading
from typing import Literal, Optional

ExecutorKind = Literal['single', 'multi', 'events']
EXECUTOR_KINDS = ('single', 'multi', 'events')


class BackgroundNode:
    """``self.node`` in ``self.context``, spun by ``self.executor`` in a daemon thread until :meth:`close`.

    ``executor``: ``'single'`` (SingleThreadedExecutor), ``'multi'`` (MultiThreadedExecutor with
    ``num_threads``: callbacks that block, e.g. a service that waits) or ``'events'`` (rclpy's
    EventsExecutor). ``spin=False`` leaves the spinning to the caller (``executor.spin_once`` or
    ``spin_until_future_complete`` in its own thread).
    """

    def __init__(self, name: str, namespace: Optional[str] = None, *, executor: ExecutorKind = 'single',
                 num_threads: int = 2, spin: bool = True, spin_period_s: float = 0.05) -> None:
        if executor not in EXECUTOR_KINDS:     # before anything is created that would then leak
            raise ValueError(f"executor must be 'single', 'multi' or 'events', not {executor!r}")
        import rclpy
        from rclpy.context import Context

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = _make_executor(executor, num_threads, self.context)
        self.executor.add_node(self.node)
        self._spin_period_s = spin_period_s
        self._thread: Optional[threading.Thread] = None
        if spin:
            self._thread = threading.Thread(target=self._spin, name=f'{name}-spin', daemon=True)
            self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=self._spin_period_s)
            except ExternalShutdownException:
                return
            except Exception:  # noqa: BLE001 - a shutdown racing the last spin; anything else is raised
                if not self.context.ok():
                    return
                raise

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down. Safe to call twice."""
        if not self.context.ok():
            return
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def _make_executor(kind: ExecutorKind, num_threads: int, context):
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'multi':
        return MultiThreadedExecutor(num_threads=num_threads, context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)
