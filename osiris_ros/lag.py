"""How far behind its input a real-time consumer runs, from its inputs' stamps alone.

A stage that processes a stream (keyframe_node and the camera) sees each message's stamp and the
moment it gets to it. Their difference is the stream's transport latency, plus the offset between
the stamps' clock and ours (a bag replayed with its original stamps: any constant), plus the time
the message waited in queues because the stage was busy. The first two are constant, so the lag is
that difference minus its smallest value over a recent window (a sliding minimum, Lemire's
monotonic deque). No message-info timestamps are needed (rclpy's EventsExecutor does not pass them).

A replay slower than real time (lock-step) also makes the difference grow although nothing waits:
use this only where the input is live (or played like a live camera).
"""

from __future__ import annotations

from collections import deque

from msg_adapters.stamps import NS_PER_S


class LagMeter:
    """Lag (s) of each processed message behind the least-delayed one of the last ``window_s``."""

    def __init__(self, window_s: float = 30.0) -> None:
        self.window_ns = int(window_s * NS_PER_S)
        self._mins: deque[tuple[int, int]] = deque()  # (stamp, delay) with increasing delays
        self._last_stamp: int | None = None

    def update(self, stamp_ns: int, now_ns: int) -> float:
        """This message's lag (s); a stamp earlier than the last one (a bag looped, a clock reset)
        starts the window again."""
        if self._last_stamp is not None and stamp_ns < self._last_stamp:
            self._mins.clear()
        self._last_stamp = stamp_ns
        delay = now_ns - stamp_ns
        while self._mins and self._mins[-1][1] >= delay:
            self._mins.pop()
        self._mins.append((stamp_ns, delay))
        while stamp_ns - self._mins[0][0] > self.window_ns:
            self._mins.popleft()
        return (delay - self._mins[0][1]) / NS_PER_S
