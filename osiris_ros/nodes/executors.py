"""The executor every Osiris process spins its nodes on.

rclpy's EventsExecutor (``rclpy.experimental``, in Jazzy since rclpy 7.1.4) dispatches each
message from a C++ event queue; the SingleThreadedExecutor rebuilds a wait set of every
subscription, timer and guard condition in Python on each wake-up. On this project's 2-core
machine a subscriber of 13 topics at 15 Hz (a VGA image among them) spent 0.36 CPU-ms per
message with the first against 0.53-0.66 with the second, and a round trip between two
processes took 0.7-0.8 ms against 1.4-2.5 ms (``scripts/bench_executor.py``, load 4-6). Over the
demo bag in lock-step the pipeline's processes took 75 CPU-s against 81 (paired runs).

``OSIRIS_EXECUTOR`` chooses: ``events`` (the default; falls back to ``single`` with one
warning where rclpy has no EventsExecutor) or ``single``. Both run every callback of a node
in one thread, so a node's callbacks stay serialised either way.
"""

from __future__ import annotations

import os
import sys

from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor

KINDS = ("events", "single")
ENV = "OSIRIS_EXECUTOR"


def executor_kind() -> str:
    """The executor ``OSIRIS_EXECUTOR`` asks for (``events`` unless set); a bad value is an error."""
    kind = os.environ.get(ENV, "events").strip() or "events"
    if kind not in KINDS:
        raise ValueError(f"{ENV}={kind!r}: expected one of {', '.join(KINDS)}")
    return kind


def make_executor(context: Context | None = None) -> Executor:
    """A new executor of the kind :func:`executor_kind` names, on ``context`` (the default one)."""
    if executor_kind() == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            print(f"{ENV}=events: this rclpy has no EventsExecutor (rclpy >= 7.1.4); "
                  "using the SingleThreadedExecutor", file=sys.stderr)
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)
