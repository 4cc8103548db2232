"""Stamp pairing of two streams (left/right images) within a tolerance.

A small approximate-time synchroniser (message_filters is not available): each
stream keeps its last few unpaired items; an arriving item is paired with the
closest-stamped pending item of the other stream within the tolerance, and
everything older than the pair is discarded (it can never pair any more).
"""

from __future__ import annotations

from collections import deque
from typing import Any


class StampPairer:
    """Pairs items of streams 0 and 1 whose stamps differ by at most tolerance_ns."""

    def __init__(self, tolerance_ns: int, max_pending: int = 10):
        self.tolerance_ns = int(tolerance_ns)
        self.pending: tuple[deque, deque] = (deque(maxlen=max_pending), deque(maxlen=max_pending))
        self.dropped = 0

    def add(self, stream: int, stamp_ns: int, item: Any) -> tuple[int, Any, Any] | None:
        """Add an item; return (stamp of stream 0, item0, item1) when it completes a pair."""
        other = self.pending[1 - stream]
        best = None
        for i, (s, _) in enumerate(other):
            if abs(s - stamp_ns) <= self.tolerance_ns and (
                best is None or abs(s - stamp_ns) < abs(other[best][0] - stamp_ns)
            ):
                best = i
        if best is None:
            mine = self.pending[stream]
            if len(mine) == mine.maxlen:
                self.dropped += 1
            mine.append((stamp_ns, item))
            return None
        s_other, item_other = other[best]
        for _ in range(best + 1):
            other.popleft()
        self.dropped += best
        mine = self.pending[stream]
        while mine and mine[0][0] < stamp_ns:
            mine.popleft()
            self.dropped += 1
        if stream == 0:
            return stamp_ns, item, item_other
        return s_other, item_other, item
