"""Rejected input: its limits, and logging it without letting the input's size or rate decide the log's size.

Shared by every node that refuses messages or requests (sim, planner, learner). A frame id is at most
:data:`MAX_FRAME_ID_LENGTH` characters (checked before the string is compared, stored or logged); strings are quoted
to :data:`QUOTE_CHARS` characters (the repr of a 16 MB string is never built), a line is at most
:data:`MAX_LOG_CHARS` characters, and a flood costs one line per :data:`REJECTION_LOG_PERIOD_S` with the
count of those not logged.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

#: Longest frame id a node takes (a header's frame_id, a frame parameter) [characters].
MAX_FRAME_ID_LENGTH = 256
#: Characters of an offending string quoted in a message or log line.
QUOTE_CHARS = 64
#: Longest rejection log line [characters] (plus the count of lines not logged).
MAX_LOG_CHARS = 300
#: At most one rejection warning per this many seconds [s].
REJECTION_LOG_PERIOD_S = 5.0


def quote(text: str, limit: int = QUOTE_CHARS) -> str:
    """``repr`` of at most ``limit`` characters of ``text``, saying how long it was if cut."""
    if len(text) <= limit:
        return repr(text)
    return f'{text[:limit]!r}... ({len(text)} characters)'


def shorten(message: str, limit: int = MAX_LOG_CHARS) -> str:
    """One line of at most ``limit`` characters (line breaks escaped, the rest cut)."""
    message = message[:limit + 1].replace('\r', '\\r').replace('\n', '\\n')
    return message if len(message) <= limit else message[:limit - 3] + '...'


class RejectionLog:
    """Warnings about rejected input: at most one line per ``period_s``, each cut to ``MAX_LOG_CHARS`` plus
    the count of the rejections not logged since the last line."""

    def __init__(self, warn: Callable[[str], None], period_s: float = REJECTION_LOG_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn = warn
        self._period_s = period_s
        self._clock = clock
        self._last: Optional[float] = None
        self._unlogged = 0
        self.total = 0
        self.last_event: Optional[float] = None   # when the last rejection happened (clock time)

    def __call__(self, message: str) -> bool:
        """Count one rejection; log it unless one was logged less than ``period_s`` ago. True if logged."""
        self.total += 1
        now = self._clock()
        self.last_event = now
        if self._last is not None and now - self._last < self._period_s:
            self._unlogged += 1
            return False
        line = shorten(message)
        if self._unlogged:
            line += f' [and {self._unlogged} more rejected in the last {now - self._last:.0f} s, not logged]'
        self._warn(line)
        self._last, self._unlogged = now, 0
        return True


__all__ = ['MAX_FRAME_ID_LENGTH', 'QUOTE_CHARS', 'MAX_LOG_CHARS', 'REJECTION_LOG_PERIOD_S', 'quote', 'shorten', 'RejectionLog']
