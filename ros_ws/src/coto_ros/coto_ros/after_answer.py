"""Work a service callback leaves for after its answer has been sent: one rule for every coto node.

In a lock-step graph every control step is a chain of service calls, and the caller waits on each answer.
Anything a server does before returning from its callback (publishing the state it just computed for
viewers and the recorder, building a path) lengthens the caller's wait, although nobody in the chain needs it
first. :class:`AfterAnswer` queues such work; the node's executor runs it, in order, as soon as the callback has
returned and rclpy has sent the answer.

Mechanism: a one-shot timer on the steady clock (sim time may stand still) with period 0, started by each
:meth:`AfterAnswer.defer`. A timer, not a guard condition: the EventsExecutor has no guard conditions, and every
executor runs timers. The timer's callback group is the caller's, so under a MultiThreadedExecutor the work
never runs beside the callbacks it must follow.

What the work sees is the caller's business: a node that must publish the state *of this answer* builds the
messages in the callback and defers only their publication (the next request may be served before the timer
runs, and change that state).
"""
from __future__ import annotations

from typing import Any, Callable, Optional

__all__ = ['AfterAnswer']


class AfterAnswer:
    """A queue of work run by ``node``'s executor after the current callback (in order, each item once)."""

    def __init__(self, node: Any, callback_group: Optional[Any] = None) -> None:
        from rclpy.clock import Clock, ClockType
        self._context = node.context
        self._node = node
        self._pending: list[Callable[[], None]] = []
        self._timer = node.create_timer(0.0, self.run_pending, callback_group=callback_group,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME), autostart=False)

    @property
    def pending(self) -> int:
        """Work items queued and not run yet."""
        return len(self._pending)

    def defer(self, work: Callable[[], None]) -> None:
        """Run ``work()`` once the current callback has returned (after the items queued before it)."""
        self._pending.append(work)
        self._timer.reset()

    def run_pending(self) -> None:
        """Run everything queued so far, oldest first (the timer's callback; a node may call it to flush)."""
        self._timer.cancel()
        pending, self._pending = self._pending, []
        for work in pending:
            work()

    def finish(self) -> None:
        """What a node's ``destroy_node`` calls: run what is still queued, so that the work of answers already
        sent (a step's state, a plan's path) is not lost, while the context can still publish. After a signal
        it is shut down and nothing can be: the queue is then dropped.

        The timer is not cancelled here but destroyed with the node: a multi-threaded executor may already
        hold it as ready, and rclpy raises in its spin thread for a timer cancelled from another thread before
        it is called (it skips one that is destroyed); fired now, it finds the queue empty."""
        if self._context.ok():
            had_work = bool(self._pending)
            self.run_pending()
            if had_work:
                self._wait_until_delivered()
        else:
            self._pending = []

    def _wait_until_delivered(self, budget_s: float = 1.0) -> None:
        """Give the reliable publications just made time to reach the readers that are matched (at most
        ``budget_s`` in all): the node's writers are destroyed right after this, and DDS drops what a destroyed
        writer has not delivered yet."""
        import time

        from rclpy.duration import Duration

        deadline = time.monotonic() + budget_s
        for publisher in list(getattr(self._node, 'publishers', [])):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))
            except Exception:      # a publisher already destroyed, a middleware without it: nothing to wait for
                continue
