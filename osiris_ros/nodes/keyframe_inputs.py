"""Subscribing to the keyframe bundle and joining its streams by the keyframe stamp.

depth_node, segmentation_node and mapping_node each consume some streams of one keyframe
(images, pose, depth, semantics). :class:`KeyframeConsumer` subscribes to the ones a node names,
converts each message with ``msg_adapters``, joins them by exact header stamp (the join key of
DESIGN.md) and calls :meth:`KeyframeConsumer.on_keyframe` once a keyframe is complete. The left and
right CameraInfo are kept as the latest received (they do not change per keyframe). A message that
cannot be converted is logged with its topic and skipped; the node keeps running.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters.camera_info import CameraModel, camera_info_to_model
from msg_adapters.images import image_to_numpy
from msg_adapters.poses import pose_stamped_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros.nodes.base import OsirisNode
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.sync import ExactTimeJoin

# stream -> (default topic, message type, converter to numpy)
STREAMS: dict[str, tuple[str, type, Callable[[Any], np.ndarray]]] = {
    "left": ("/osiris/keyframe/left/image_rect", Image, image_to_numpy),
    "right": ("/osiris/keyframe/right/image_rect", Image, image_to_numpy),
    "pose": ("/osiris/keyframe/pose", PoseStamped, pose_stamped_to_matrix),
    "depth": ("/osiris/keyframe/depth", Image, image_to_numpy),
    "semantics": ("/osiris/keyframe/semantics", Image, image_to_numpy),
}
CAMERA_INFO_TOPICS = {
    "left": "/osiris/keyframe/left/camera_info",
    "right": "/osiris/keyframe/right/camera_info",
}


@dataclass(frozen=True)
class Keyframe:
    """The joined streams of one keyframe, as numpy, with its header."""

    stamp_ns: int
    header: Any
    data: dict[str, np.ndarray]
    left_camera: CameraModel
    right_camera: CameraModel | None


class KeyframeConsumer(OsirisNode):
    """Base of nodes that process complete keyframes."""

    def subscribe_keyframes(self, streams: Iterable[str], need_right_camera: bool = False) -> None:
        """Subscribe to ``streams`` (names of :data:`STREAMS`; topics are ``topic_<name>`` params)."""
        self._streams = tuple(streams)
        self._need_right = need_right_camera
        self._join = ExactTimeJoin(self._streams, max_pending=int(self.param("max_pending_keyframes", 10)))
        self._cameras: dict[str, CameraModel] = {}
        self._waiting_logged = False
        qos = reliable_qos()
        for name in self._streams:
            default_topic, msg_type, convert = STREAMS[name]
            topic = self.param(f"topic_{name}", default_topic)
            self.create_subscription(msg_type, topic, self._make_callback(name, topic, convert), qos)
        for side in ("left", "right") if need_right_camera else ("left",):
            topic = self.param(f"topic_{side}_camera_info", CAMERA_INFO_TOPICS[side])
            self.create_subscription(CameraInfo, topic, self._make_info_callback(side, topic), qos)

    def _make_info_callback(self, side: str, topic: str) -> Callable[[CameraInfo], None]:
        def callback(msg: CameraInfo) -> None:
            try:
                self._cameras[side] = camera_info_to_model(msg)
            except ValueError as exc:
                self.get_logger().error(f"{topic}: bad CameraInfo, ignored: {exc}")

        return callback

    def _make_callback(self, name: str, topic: str, convert: Callable[[Any], np.ndarray]) -> Callable:
        def callback(msg: Any) -> None:
            try:
                value = convert(msg)
            except ValueError as exc:
                self.get_logger().error(f"{topic}: cannot convert message, skipped: {exc}")
                return
            stamp_ns = stamp_to_ns(msg.header.stamp)
            joined = self._join.add(name, stamp_ns, (msg.header, value))
            if joined is not None:
                self._dispatch(stamp_ns, joined)

        return callback

    def _dispatch(self, stamp_ns: int, joined: dict[str, tuple[Any, np.ndarray]]) -> None:
        left = self._cameras.get("left")
        right = self._cameras.get("right")
        if left is None or (self._need_right and right is None):
            if not self._waiting_logged:
                self.get_logger().warning("keyframe skipped: no CameraInfo received yet (waiting for it)")
                self._waiting_logged = True
            return
        header = joined[self._streams[0]][0]
        frame = Keyframe(stamp_ns, header, {k: v for k, (_, v) in joined.items()}, left, right)
        try:
            self.on_keyframe(frame)
        except ValueError as exc:
            self.get_logger().error(f"keyframe {stamp_ns}: skipped: {exc}")

    def on_keyframe(self, keyframe: Keyframe) -> None:
        """Process one complete keyframe (override). Raise ValueError to skip it with a log line."""
        raise NotImplementedError
