"""Exact-time join of several streams by header stamp (DESIGN.md: the keyframe stamp is the key).

message_filters is not available in our stack, and the pipeline's contract is simpler than what it
offers: every message of one keyframe carries the keyframe's original stamp, so a keyframe is ready
when one message of each stream with that stamp has arrived. Incomplete stamps are dropped oldest
first once more than ``max_pending`` are waiting (a stream lost a message), and counted.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from typing import Any


class ExactTimeJoin:
    """Collects items of the named ``streams``; returns all of them once a stamp is complete."""

    def __init__(self, streams: Iterable[str], max_pending: int = 10) -> None:
        self.streams = tuple(streams)
        if len(set(self.streams)) != len(self.streams) or not self.streams:
            raise ValueError(f"ExactTimeJoin: stream names must be unique and non-empty, got {self.streams}")
        self.max_pending = max_pending
        self._pending: OrderedDict[int, dict[str, Any]] = OrderedDict()
        self.dropped = 0

    def add(self, stream: str, stamp_ns: int, item: Any) -> dict[str, Any] | None:
        """Add ``item`` of ``stream`` at ``stamp_ns``; return {stream: item} when the stamp is complete."""
        if stream not in self.streams:
            raise KeyError(f"ExactTimeJoin: unknown stream {stream!r}, expected one of {self.streams}")
        group = self._pending.setdefault(int(stamp_ns), {})
        group[stream] = item
        if len(group) == len(self.streams):
            del self._pending[int(stamp_ns)]
            return group
        while len(self._pending) > self.max_pending:
            self._pending.popitem(last=False)
            self.dropped += 1
        return None

    @property
    def pending(self) -> int:
        return len(self._pending)
