"""QoS profiles of every Osiris topic, in one place.

- sensor input (camera images, CameraInfo): BEST_EFFORT by default like the ZED driver, or RELIABLE
  (parameter ``reliable_sensors``), which lock-step bag replay needs so that no frame is dropped;
- pipeline streams (keyframes, places, objects): RELIABLE, volatile;
- the scene graph: latched, i.e. RELIABLE + TRANSIENT_LOCAL with depth 1, so a planner that starts
  late still receives the last graph.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)


def sensor_qos(reliable: bool = False, depth: int = 5) -> QoSProfile:
    """QoS for camera streams; best-effort unless ``reliable``."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def reliable_qos(depth: int = 10) -> QoSProfile:
    """QoS for pipeline streams between Osiris nodes."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
