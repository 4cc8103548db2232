"""ROS-free playback schedule: rate, start offset, duration, loop, remapping and lock-step.

:class:`Player` walks a :class:`~osiris_ros.playback.bag_source.BagSource` and hands each message
(CDR bytes) to a ``publish`` callable when it is due:

- **timing**: message ``i`` is due at ``wall0 + (t_i - t0) / rate`` (``rate`` = 0: as fast as
  possible); after a lock-step wait the anchor ``(wall0, t0)`` moves to the released message, so a
  slow pipeline pauses the bag instead of making it burst;
- **lock-step** (:class:`LockstepGate`): before publishing the next message of the trigger topic
  (e.g. the left image), wait until the previous one was acknowledged (a message carrying its
  header stamp, e.g. ``/osiris/odometry``) or ``timeout_s`` passed. Other topics (right image,
  camera_info) flow freely between triggers, so a stereo pipeline gets both images of a frame.
  Offline evaluation then is deterministic and as fast as the pipeline allows.
"""

from __future__ import annotations

import enum
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from osiris_ros.playback.bag_source import BagMessage, BagSource

NS_PER_S = 1_000_000_000


def parse_remaps(rules: Iterable[str]) -> dict[str, str]:
    """``["from:=to", ...]`` -> ``{from: to}``; malformed rules raise ValueError naming them."""
    remap: dict[str, str] = {}
    for rule in rules:
        source, sep, target = rule.partition(":=")
        if not sep or not source.strip() or not target.strip():
            raise ValueError(f"remap rule {rule!r}: expected 'from_topic:=to_topic'")
        remap[source.strip()] = target.strip()
    return remap


def header_stamp_ns(cdr: bytes) -> int:
    """Header stamp of a CDR message whose first field is ``std_msgs/Header`` (Image, Odometry...)."""
    if len(cdr) < 12:
        raise ValueError(f"CDR message of {len(cdr)} bytes is too short to hold a header stamp")
    order = "<" if cdr[1] & 0x01 else ">"  # encapsulation id: odd = little endian (CDR and XCDR2)
    sec, nanosec = struct.unpack_from(order + "iI", cdr, 4)
    return sec * NS_PER_S + nanosec


class GateState(enum.Enum):
    OPEN = "open"  # nothing unacknowledged: the next trigger may go
    WAITING = "waiting"  # one trigger published, its acknowledgement pending


@dataclass
class LockstepGate:
    """At most one unacknowledged trigger message; released by its ack or by a timeout.

    Not thread-safe by itself: :class:`Player` guards it with its condition variable.
    """

    timeout_s: float
    state: GateState = GateState.OPEN
    pending_stamp_ns: int | None = None
    deadline: float = 0.0
    timeouts: list[int] = field(default_factory=list)  # stamps released by timeout
    acknowledged: int = 0

    def on_trigger(self, stamp_ns: int, now: float) -> None:
        """A trigger with ``stamp_ns`` is about to be published (register before publishing)."""
        if self.state is GateState.WAITING:
            raise RuntimeError(
                f"lock-step: trigger {stamp_ns} while {self.pending_stamp_ns} is unacknowledged"
            )
        self.state, self.pending_stamp_ns, self.deadline = GateState.WAITING, stamp_ns, now + self.timeout_s

    def on_ack(self, stamp_ns: int) -> bool:
        """An acknowledgement arrived; opens the gate if it names the pending stamp."""
        if self.state is GateState.WAITING and stamp_ns == self.pending_stamp_ns:
            self.state, self.pending_stamp_ns = GateState.OPEN, None
            self.acknowledged += 1
            return True
        return False

    def poll(self, now: float) -> GateState:
        """Current state after applying the timeout (a timed-out trigger opens the gate)."""
        if self.state is GateState.WAITING and now >= self.deadline:
            self.timeouts.append(int(self.pending_stamp_ns or 0))
            self.state, self.pending_stamp_ns = GateState.OPEN, None
        return self.state


@dataclass
class PlaybackConfig:
    """What to play and how (all times in seconds of bag time)."""

    rate: float = 1.0  # speed factor; 0 = as fast as possible
    start_offset_s: float = 0.0  # skip this much of the bag's beginning
    duration_s: float = 0.0  # play this much (0 = to the end)
    loop: bool = False
    remap: dict[str, str] = field(default_factory=dict)
    lockstep_trigger_topic: str = ""  # "" = no lock-step (topic name as recorded, before remapping)
    lockstep_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.rate < 0 or self.start_offset_s < 0 or self.duration_s < 0 or self.lockstep_timeout_s <= 0:
            raise ValueError(
                f"playback: rate, start_offset and duration must be >= 0 and lockstep_timeout > 0, got {self}"
            )


@dataclass
class PlaybackStats:
    published: int = 0
    loops: int = 0
    lockstep_waits_s: float = 0.0
    lockstep_timeouts: list[int] = field(default_factory=list)


Publish = Callable[[str, str, bytes], None]  # (output topic, msgtype, cdr)


class Player:
    """Plays a bag through ``publish``.

    :meth:`run` blocks (a playback thread); :meth:`acknowledge` and :meth:`stop` come from others.
    """

    def __init__(
        self,
        source: BagSource,
        config: PlaybackConfig,
        publish: Publish,
        publish_clock: Callable[[int], None] | None = None,
        topics: Iterable[str] | None = None,
        on_timeout: Callable[[int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source, self.config, self.publish, self.publish_clock = source, config, publish, publish_clock
        self.on_timeout = on_timeout  # called with the stamp of a trigger released by timeout
        self.topics = None if topics is None else set(topics)
        self.clock = clock
        self.gate = LockstepGate(config.lockstep_timeout_s) if config.lockstep_trigger_topic else None
        self.stats = PlaybackStats()
        self._cond = threading.Condition()
        self._stopped = False

    # -- called from other threads -------------------------------------------------------------
    def acknowledge(self, stamp_ns: int) -> None:
        """The pipeline finished the frame with ``stamp_ns``."""
        with self._cond:
            if self.gate is not None and self.gate.on_ack(stamp_ns):
                self._cond.notify_all()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()

    @property
    def stopped(self) -> bool:
        return self._stopped

    # -- the playback thread --------------------------------------------------------------------
    def window(self) -> tuple[int, int | None]:
        """[start, stop) log-time window in ns from the start offset and duration."""
        start = self.source.start_ns + round(self.config.start_offset_s * NS_PER_S)
        stop = start + round(self.config.duration_s * NS_PER_S) if self.config.duration_s > 0 else None
        return start, stop

    def run(self) -> PlaybackStats:
        """Play (and loop) until the end of the window or :meth:`stop`; returns the statistics."""
        start, stop = self.window()
        while not self._stopped:
            self._play_once(start, stop)
            if not self.config.loop or self._stopped:
                break
            self.stats.loops += 1
        if self.gate is not None:
            self.stats.lockstep_timeouts = list(self.gate.timeouts)
        return self.stats

    def _play_once(self, start: int, stop: int | None) -> None:
        anchor: tuple[float, int] | None = None  # (wall time, bag time) of the pacing origin
        last_clock = -1
        for msg in self.source.messages(self.topics, start, stop):
            if anchor is None:
                anchor = (self.clock(), msg.log_time_ns)
            if not self._sleep_until(anchor, msg.log_time_ns):
                return
            if self.gate is not None and msg.topic == self.config.lockstep_trigger_topic:
                if self._wait_gate():
                    anchor = (self.clock(), msg.log_time_ns)
                if self._stopped:
                    return
                with self._cond:
                    self.gate.on_trigger(header_stamp_ns(msg.cdr), self.clock())
            if self.publish_clock is not None and msg.log_time_ns > last_clock:
                self.publish_clock(msg.log_time_ns)
                last_clock = msg.log_time_ns
            self._publish(msg)
        if self.gate is not None:  # the last frame gets its acknowledgement time too
            self._wait_gate()

    def _publish(self, msg: BagMessage) -> None:
        self.publish(self.config.remap.get(msg.topic, msg.topic), msg.msgtype, msg.cdr)
        self.stats.published += 1

    def _sleep_until(self, anchor: tuple[float, int], log_time_ns: int) -> bool:
        """Wait until ``log_time_ns`` is due; False if stopped meanwhile."""
        if self.config.rate > 0:
            due = anchor[0] + (log_time_ns - anchor[1]) / NS_PER_S / self.config.rate
            with self._cond:
                while not self._stopped and (remaining := due - self.clock()) > 0:
                    self._cond.wait(remaining)
        return not self._stopped

    def _wait_gate(self) -> bool:
        """Block while the gate waits for an ack (or its timeout); True if it had to wait."""
        assert self.gate is not None
        began = self.clock()
        waited = False
        with self._cond:
            timeouts = len(self.gate.timeouts)
            while not self._stopped and self.gate.poll(self.clock()) is GateState.WAITING:
                waited = True
                self._cond.wait(max(0.0, self.gate.deadline - self.clock()))
            timed_out = self.gate.timeouts[timeouts:]
        self.stats.lockstep_waits_s += self.clock() - began
        if timed_out and self.on_timeout is not None:
            self.on_timeout(timed_out[0])
        return waited
