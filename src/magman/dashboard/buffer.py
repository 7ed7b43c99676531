"""The bounded drop-oldest buffer between a replay and the page (a live loop writes into the shared ring).

A replay's player (in the server's process) calls :meth:`StateBuffer.publish` and never waits for a
reader: a full buffer drops its oldest item. Readers ask for everything after the sequence number they
last saw (:meth:`StateBuffer.since`, the same call as the shared ring's); a reader that fell behind by
more than the capacity simply misses the dropped items and is told how many (``dropped``).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any


class StateBuffer:
    """Numbered items, the newest ``capacity`` kept; ``publish`` is O(1) and never blocks for long.

    The lock is held only for an append or for copying out the items a reader asks for (a few
    hundred references), never while anything is sent.
    """

    def __init__(self, capacity: int = 512):
        if capacity < 1:
            raise ValueError(f"capacity = {capacity}: must be >= 1")
        self.capacity = int(capacity)
        self._items: deque[tuple[int, Any]] = deque(maxlen=self.capacity)
        self._lock = threading.Lock()
        self._next = 0
        self.dropped = 0
        """Items pushed out before any reader could have fetched them all (a full buffer dropped them)."""

    def publish(self, item: Any) -> int:
        """Append ``item``; returns its sequence number."""
        with self._lock:
            if len(self._items) == self.capacity:
                self.dropped += 1
            sequence = self._next
            self._items.append((sequence, item))
            self._next = sequence + 1
        return sequence

    @property
    def last_sequence(self) -> int:
        """Sequence number of the newest item (-1 when empty)."""
        return self._next - 1

    def since(self, sequence: int, limit: int | None = None) -> tuple[list[Any], int, int]:
        """Items numbered after ``sequence`` (oldest first, at most the newest ``limit``).

        Returns ``(items, newest sequence, items missed)``; ``missed`` counts the items after
        ``sequence`` that were dropped before this call (or skipped by ``limit``).
        """
        with self._lock:
            newest = self._next - 1
            if newest <= sequence:
                return [], newest, 0
            oldest = self._items[0][0] if self._items else self._next
            start = max(sequence + 1, oldest)
            missed = start - (sequence + 1)
            skip = start - oldest
            items = [item for _, item in list(self._items)[skip:]]
        if limit is not None and len(items) > limit:
            missed += len(items) - limit
            items = items[-limit:]
        return items, newest, missed

    def latest(self) -> Any:
        """The newest item (None when empty)."""
        with self._lock:
            return self._items[-1][1] if self._items else None

    def clear(self) -> None:
        """Forget every item (numbering continues, so readers are not confused)."""
        with self._lock:
            self._items.clear()
