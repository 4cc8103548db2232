"""QoS profiles of every Osiris topic, in one place.

- sensor input (camera images, CameraInfo): BEST_EFFORT by default like the ZED driver, or RELIABLE
  (parameter ``reliable_sensors``), which lock-step bag replay needs so that no frame is dropped; a
  history of :data:`SENSOR_DEPTH` frames (2 s of a 15 Hz camera), so that a subscriber busy with a
  keyframe, or starved of CPU for a moment, catches up instead of dropping frames (rclcpp's
  SensorDataQoS keeps 5: a third of a second, which a 2-core robot computer often exceeds);
- pipeline streams (keyframes, depth, semantics, vertices): RELIABLE, volatile, a history of
  :data:`PIPELINE_DEPTH` keyframes (about 10 s of a drive at 1 m/s): a stage that falls behind for a
  while (a slow keyframe, a CPU taken by others) catches up instead of losing keyframes, and keeps
  that memory only while it is behind;
- places and objects: RELIABLE + TRANSIENT_LOCAL with a history (``history_qos``), so that a
  restarted scene_graph_node receives the updates it missed while it was down;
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


def _keep_last(depth: int, reliable: bool, durable: bool) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE,
    )


SENSOR_DEPTH = 30


def sensor_qos(reliable: bool = False, depth: int = SENSOR_DEPTH) -> QoSProfile:
    """QoS for camera streams; best-effort unless ``reliable``."""
    return _keep_last(depth, reliable, durable=False)


PIPELINE_DEPTH = 30


def reliable_qos(depth: int = PIPELINE_DEPTH) -> QoSProfile:
    """QoS for pipeline streams between Osiris nodes."""
    return _keep_last(depth, reliable=True, durable=False)


def history_qos(depth: int = 200) -> QoSProfile:
    """QoS of streams a restarted subscriber must catch up on (places, objects): the last ``depth``."""
    return _keep_last(depth, reliable=True, durable=True)


LATCHED_QOS = _keep_last(1, reliable=True, durable=True)
