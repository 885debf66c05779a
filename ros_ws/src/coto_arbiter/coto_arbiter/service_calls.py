"""Service calls with deadlines, for the arbiter node's worker thread (no rclpy import: any client with
``service_is_ready``, ``call_async``, ``remove_pending_request`` and ``service_name``, as rclpy's has).

A request is sent with ``call_async``; waiting for its answer blocks on a ``threading.Event`` set by the future's
done callback (the executor delivers answers on another thread), so a wait never polls, and :meth:`wake_all`
(at shutdown) ends every wait at once. An answer that did not come in time is removed from the client, so it
is dropped on arrival and never mistaken for the next one.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Optional

from coto_arbiter.arbiter_core import Answer, answer_deadline


@dataclass
class PendingCall:
    """A request in flight: its future, when it left, and the event its done callback sets."""

    client: Any
    future: Any
    started: float                      # perf_counter() when it was sent
    event: Optional[threading.Event]
    problem: str = ''                   # why nothing was sent (service absent)
    answered: float = math.nan          # perf_counter() when the answer was delivered
    timeout_s: Optional[float] = None   # a deadline of its own (a cold plan in lock-step), else the caller's


class ServiceCalls:
    """Sends requests and waits (bounded) for their answers; ``stop`` set means the caller is stopping."""

    def __init__(self, stop: threading.Event) -> None:
        self._stop = stop
        self._lock = threading.Lock()
        self._waits: set[threading.Event] = set()

    def send(self, client: Any, request: Any) -> PendingCall:
        """Start a call (never blocks)."""
        started = time.perf_counter()
        if not client.service_is_ready():
            return PendingCall(client, None, started, None, f'{client.service_name}: service absent')
        call = PendingCall(client, client.call_async(request), started, threading.Event())

        def answered(_future) -> None:
            call.answered = time.perf_counter()
            call.event.set()
        call.future.add_done_callback(answered)
        return call

    def answer(self, call: PendingCall, timeout_s: float, step_began_s: float = -math.inf,
               reply: Callable[[Any], Any] = lambda response: response) -> Answer:
        """The call's response (as ``reply`` of it) if it arrives by :func:`answer_deadline`; else why not.
        ``timeout_s`` is the caller's deadline, for a call that has none of its own (``PendingCall.timeout_s``)."""
        if call.future is None:
            return Answer(problem=call.problem)
        if call.timeout_s is not None:
            timeout_s = call.timeout_s
        deadline = answer_deadline(call.started, step_began_s, timeout_s)
        with self._lock:
            self._waits.add(call.event)
        try:
            if not self._stop.is_set():
                call.event.wait(max(deadline - time.perf_counter(), 0.0))
        finally:
            with self._lock:
                self._waits.discard(call.event)
        future, name = call.future, call.client.service_name
        if not future.done():
            latency_s = time.perf_counter() - call.started
            call.client.remove_pending_request(future)
            if self._stop.is_set():
                return Answer(latency_s=latency_s, problem=f'{name}: arbiter stopping')
            return Answer(latency_s=latency_s, late=True, problem=f'{name}: no answer within {timeout_s * 1e3:.1f} ms')
        # Request -> answer delivered (a look-ahead answer may have waited for its step since).
        latency_s = (call.answered if math.isfinite(call.answered) else time.perf_counter()) - call.started
        if future.exception() is not None:
            return Answer(latency_s=latency_s, problem=f'{name}: {future.exception()!r}')
        return Answer(reply(future.result()), latency_s)

    @staticmethod
    def abandon(calls: Optional[Iterable[Optional[PendingCall]]]) -> None:
        """Forget requests whose answers are no longer wanted (a late answer is then dropped on arrival)."""
        for call in calls or ():
            if call is not None and call.future is not None and not call.future.done():
                call.client.remove_pending_request(call.future)

    def wait_ready(self, clients: Iterable[Any], deadline_s: float, poll_s: float = 0.02) -> list[str]:
        """Wait until every client's service is ready, ``time.monotonic()`` passes ``deadline_s`` or the caller
        stops; returns the names of the services still absent."""
        clients = list(clients)
        while not all(client.service_is_ready() for client in clients) and time.monotonic() < deadline_s:
            if self._stop.wait(poll_s):
                break
        return [client.service_name for client in clients if not client.service_is_ready()]

    def first_answer(self, client: Any, request: Any, deadline_s: float, attempt_s: float = 1.0) -> bool:
        """Ask ``request`` again every ``attempt_s`` until one attempt is answered (True) or ``time.monotonic()``
        passes ``deadline_s`` (False); for a request that changes nothing, whose first answer may be lost. True
        too when the caller stops meanwhile."""
        while time.monotonic() < deadline_s and not self._stop.is_set():
            answered = threading.Event()
            future = client.call_async(request)
            # Bound now: an answer to an earlier attempt, arriving late, must not count as this one's.
            future.add_done_callback(lambda _f, answered=answered: answered.set())
            if answered.wait(min(attempt_s, max(0.0, deadline_s - time.monotonic()))) or self._stop.is_set():
                return True
            client.remove_pending_request(future)      # a late answer to it is dropped
        return False

    def wake_all(self) -> None:
        """End every wait now (the caller is stopping)."""
        with self._lock:
            for event in self._waits:
                event.set()
