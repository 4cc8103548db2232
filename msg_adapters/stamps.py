"""ROS time stamps <-> integer nanoseconds (the join key of every Osiris keyframe)."""

from __future__ import annotations

from typing import Any

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (``sec``/``nanosec``; ROS 1 ``secs``/``nsecs`` too) -> nanoseconds."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
    if hasattr(stamp, "nsecs"):
        return int(stamp.secs) * NS_PER_S + int(stamp.nsecs)
    raise TypeError(f"stamp: expected a Time message with sec/nanosec, got {type(stamp).__name__}")


def ns_to_stamp(ns: int) -> Any:
    """Nanoseconds -> ``builtin_interfaces.msg.Time`` (rclpy)."""
    from builtin_interfaces.msg import Time

    if ns < 0:
        raise ValueError(f"stamp: nanoseconds must be >= 0, got {ns}")
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def as_stamp(stamp: Any) -> Any:
    """Accept nanoseconds or a Time message; return an rclpy ``Time``."""
    return ns_to_stamp(stamp if isinstance(stamp, int) else stamp_to_ns(stamp))


def make_header(stamp: Any, frame_id: str) -> Any:
    """``std_msgs.msg.Header`` with ``stamp`` (ns or Time) and ``frame_id``."""
    from std_msgs.msg import Header

    return Header(stamp=as_stamp(stamp), frame_id=frame_id)
