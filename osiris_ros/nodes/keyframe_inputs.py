"""Subscribing to the keyframe bundle and joining its streams by the keyframe stamp.

depth_node, segmentation_node and mapping_node each consume some streams of one keyframe
(images, pose, depth, semantics). :class:`KeyframeConsumer` subscribes to the ones a node names,
converts each message with ``msg_adapters``, joins them by exact header stamp (the keyframe stamp
is the join key) and calls :meth:`KeyframeConsumer.on_keyframe` once a keyframe is complete. The left and
right CameraInfo are kept as the latest received (they do not change per keyframe). A message that
cannot be converted or processed is logged with its topic and skipped by the node base's guard;
the node keeps running. Topics are the node's ``topics.keyframe_*`` parameters.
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
from osiris_ros.settings import setting
from osiris_ros.sync import ExactTimeJoin

# stream -> (its topic parameter, message type, converter to numpy)
STREAMS: dict[str, tuple[str, type, Callable[[Any], np.ndarray]]] = {
    "left": ("keyframe_left_image", Image, image_to_numpy),
    "right": ("keyframe_right_image", Image, image_to_numpy),
    "pose": ("keyframe_pose", PoseStamped, pose_stamped_to_matrix),
    "depth": ("keyframe_depth", Image, image_to_numpy),
    "semantics": ("keyframe_semantics", Image, image_to_numpy),
}
CAMERA_INFO_TOPICS = {"left": "keyframe_left_camera_info", "right": "keyframe_right_camera_info"}


@dataclass(frozen=True)
class KeyframeInputConfig:
    """How a consumer joins the streams of one keyframe."""

    max_pending: int = setting(10, "incomplete keyframes held at most (oldest dropped first)", lo=1)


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

    def subscribe_keyframes(
        self,
        streams: Iterable[str],
        topics: Any,
        config: KeyframeInputConfig | None = None,
        need_right_camera: bool = False,
    ) -> None:
        """Subscribe to ``streams`` (names of :data:`STREAMS`) on the node's ``topics`` config."""
        self._streams = tuple(streams)
        self._need_right = need_right_camera
        self._join = ExactTimeJoin(self._streams, max_pending=(config or KeyframeInputConfig()).max_pending)
        self._cameras: dict[str, CameraModel] = {}
        self._waiting_logged = False
        qos = reliable_qos()
        for name in self._streams:
            field_name, msg_type, convert = STREAMS[name]
            callback = self._make_callback(name, convert)
            self.create_subscription(msg_type, getattr(topics, field_name), callback, qos)
        for side in ("left", "right") if need_right_camera else ("left",):
            topic = getattr(topics, CAMERA_INFO_TOPICS[side])
            self.create_subscription(CameraInfo, topic, self._make_info_callback(side), qos)

    def _make_info_callback(self, side: str) -> Callable[[CameraInfo], None]:
        def callback(msg: CameraInfo) -> None:
            self._cameras[side] = camera_info_to_model(msg)

        return callback

    def _make_callback(self, name: str, convert: Callable[[Any], np.ndarray]) -> Callable:
        def callback(msg: Any) -> None:
            value = convert(msg)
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
        self.on_keyframe(frame)

    def on_keyframe(self, keyframe: Keyframe) -> None:
        """Process one complete keyframe (override). An exception skips it with one log line."""
        raise NotImplementedError
