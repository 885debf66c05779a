"""What a plan request may cost when plans keep failing: a limit on expensive failures (rclpy-free).

A request whose solve runs past the hard bound costs the machine ``solve_timeout_s`` of solver CPU plus a new
worker process (a fresh interpreter that imports CasADi and builds the NLP), about half a second to a second of
CPU in all. On a machine whose cores the 20 Hz control loop needs, a client that keeps sending such requests
takes that CPU from the loop (and, with a worker restarting after each, leaves the planner answering almost
nothing). :class:`FailureLimit` counts these failures (a worker abandoned and replaced) in a sliding window;
once ``failed_solve_limit`` of them fall within ``failed_solve_window_s``, requests are answered at once with
the previous plan shifted (degraded, ``status`` starting with :data:`PAUSED_STATUS`), without solving and
without risking another worker, until the oldest of them leaves the window. A solve that is merely late
(past ``time_budget_s``, answered by the solver) is not counted: it costs at most the budget, and a loaded
machine has them without any hostile client.

The limit is global, not per client: rclpy hands a service callback the request only (its
``rmw_request_id_t`` carries a sequence number, not the client's identity). Requests that fail validation
are not counted: they are answered from the validation alone (microseconds, no solver), and counting them
would let any client pause planning for every client with a NaN.
"""
from __future__ import annotations

import collections
import time
from typing import Callable

#: How a paused answer's status begins (the node's clients look for it in ``Plan.Response.status``).
PAUSED_STATUS = 'solver paused'


class FailureLimit:
    """At most ``limit`` expensive failures in any ``window_s``; ``limit = 0`` is no limit.

    Memory is bounded by ``limit`` timestamps whatever the input.
    """

    def __init__(self, limit: int, window_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if limit < 0 or not window_s > 0.0:
            raise ValueError(f'a failure limit needs limit >= 0 and window_s > 0, got {limit}, {window_s}')
        self.limit = int(limit)
        self.window_s = float(window_s)
        self._clock = clock
        self._failures: collections.deque[float] = collections.deque(maxlen=max(self.limit, 1))

    def record(self) -> None:
        """Count one expensive failure, now."""
        self._failures.append(self._clock())

    def reached(self) -> bool:
        """``limit`` failures happened within the last ``window_s``: do not solve now."""
        if self.limit == 0 or len(self._failures) < self.limit:
            return False
        return self._clock() - self._failures[0] < self.window_s

    def pause_reason(self) -> str:
        """Why an answer is given without solving (when :meth:`reached`)."""
        resume = max(self.window_s - (self._clock() - self._failures[0]), 0.0)
        return (f'{PAUSED_STATUS}: {self.limit} solves in the last {self.window_s:g} s ran past the hard bound '
                f'and their workers were replaced (failed_solve_limit={self.limit} per failed_solve_window_s='
                f'{self.window_s:g} s); solving again in {resume:.1f} s')
