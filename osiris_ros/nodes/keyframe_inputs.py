"""Subscribing to the keyframe bundle and joining its streams by the keyframe stamp.

depth_node, segmentation_node and mapping_node each consume some streams of one keyframe
(images, pose, depth, semantics). :class:`KeyframeConsumer` subscribes to the ones a node names,
converts and checks each message at the boundary (``osiris_ros/validation.py``: 8-bit images,
depth 32FC1 metres or 16UC1 millimetres -> metres, class ids mono8/8UC1, a usable size), joins
them by header stamp with the pipeline's one :class:`~osiris_ros.sync.StampJoiner` and calls
:meth:`KeyframeConsumer.on_keyframe` once a keyframe is complete and its CameraInfo is known.

A keyframe that arrives before its CameraInfo is held (not dropped) until the CameraInfo comes; a
keyframe whose parts never all come is dropped after a bounded wait with a warning naming the
part; the images must match the CameraInfo's size. Stamps repeated or going backwards are refused
with a warning. The left and right CameraInfo are kept as the latest received. A message that
cannot be converted or processed is logged with its topic and skipped by the node base's guard;
the node keeps running. Topics are the node's ``topics.keyframe_*`` parameters.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters.camera_info import CameraModel, camera_info_to_model
from msg_adapters.poses import odometry_to_matrix, pose_stamped_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros import validation
from osiris_ros.nodes.base import OsirisNode
from osiris_ros.nodes.qos import reliable_qos, sensor_qos
from osiris_ros.perception.true_poses import TruePoses
from osiris_ros.settings import setting
from osiris_ros.sync import NS_PER_S, StampJoiner

# stream -> (its topic parameter, message type, converter to numpy (msg, topic) -> array)
STREAMS: dict[str, tuple[str, type, Callable[[Any, str], np.ndarray]]] = {
    "left": ("keyframe_left_image", Image, validation.image_pixels),
    "right": ("keyframe_right_image", Image, validation.image_pixels),
    "pose": ("keyframe_pose", PoseStamped, lambda msg, _topic: pose_stamped_to_matrix(msg)),
    "depth": ("keyframe_depth", Image, validation.depth_metres),
    "semantics": ("keyframe_semantics", Image, validation.label_image),
}
CAMERA_INFO_TOPICS = {"left": "keyframe_left_camera_info", "right": "keyframe_right_camera_info"}


@dataclass(frozen=True)
class KeyframeInputConfig:
    """How a consumer joins the streams of one keyframe."""

    max_pending: int = setting(50, "incomplete keyframes held at most (oldest dropped first)", lo=1)
    max_wait: float = setting(
        30.0, "s a keyframe waits for its missing parts (and CameraInfo) before it is dropped", lo=0
    )
    starve_after: int = setting(
        10, "keyframes without a message on an input before one 'starved' warning (0 = off)", lo=0
    )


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
        cfg = config or KeyframeInputConfig()
        self._streams = tuple(streams)
        self._need_right = need_right_camera
        self._join = StampJoiner(
            self._streams, timeout_ns=int(cfg.max_wait * NS_PER_S), max_pending=cfg.max_pending
        )
        self._cameras: dict[str, CameraModel] = {}
        self._topics = {name: getattr(topics, STREAMS[name][0]) for name in self._streams}
        self._info_topics = {
            side: getattr(topics, CAMERA_INFO_TOPICS[side])
            for side in (("left", "right") if need_right_camera else ("left",))
        }
        self._held_logged = False
        qos = reliable_qos()
        for name in self._streams:
            _, msg_type, convert = STREAMS[name]
            topic = self._topics[name]
            self.create_subscription(msg_type, topic, self._make_callback(name, topic, convert), qos)
        for side, topic in self._info_topics.items():
            self.create_subscription(CameraInfo, topic, self._make_info_callback(side), qos)
        self.create_timer(0.5, self._release)  # expiry of keyframes whose parts never came
        inputs = [*self._topics.values(), *self._info_topics.values()]
        self.watch_inputs(inputs, topics.keyframe_pose, cfg.starve_after)

    def subscribe_true_poses(self, topic: str, T_base_camera: np.ndarray,  # noqa: N803
                             reliable: bool = False) -> TruePoses:
        """The simulator's true poses on ``topic`` (nav_msgs/Odometry, odom -> base), kept by stamp for
        a ``ground_truth`` backend (``perception/true_poses.py``). Best effort unless ``reliable``, as
        the bag player publishes it: reliable in lock-step, where a pose lost to a full receive
        buffer (best effort beside the images' bursts) would lose its keyframe."""
        poses = TruePoses(T_base_camera, topic)

        def callback(msg: Odometry) -> None:
            poses.add(stamp_to_ns(msg.header.stamp), odometry_to_matrix(msg))

        self.create_subscription(Odometry, topic, callback, sensor_qos(reliable))
        return poses

    def _make_info_callback(self, side: str) -> Callable[[CameraInfo], None]:
        def callback(msg: CameraInfo) -> None:
            self._cameras[side] = camera_info_to_model(msg)
            self._release()

        return callback

    def _make_callback(self, name: str, topic: str, convert: Callable[[Any, str], np.ndarray]) -> Callable:
        def callback(msg: Any) -> None:
            value = convert(msg, topic)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            refused = self._join.add(name, stamp_ns, (msg.header, value), time.monotonic_ns())
            if refused:
                raise validation.InputError(f"{topic}: {refused}")
            self._release()

        return callback

    def _missing_cameras(self) -> list[str]:
        return [self._info_topics[s] for s in self._info_topics if s not in self._cameras]

    def _release(self) -> None:
        waiting = self._missing_cameras()
        if waiting and len(self._join) and not self._held_logged:
            self.get_logger().warning(f"keyframes held: no CameraInfo on {waiting} yet (waiting for it)")
            self._held_logged = True
        result = self._join.pop(time.monotonic_ns(), hold=bool(waiting))
        for dropped in result.expired:
            parts = [self._topics[p] for p in dropped.missing] or waiting
            self.report_skipped(
                "keyframe join", validation.InputError(f"keyframe {dropped.stamp_ns} dropped: "
                                                       f"nothing came on {parts}"),
                "every part of a keyframe (and its CameraInfo) within max_wait", dropped=True,
            )
        for joined in result.released:
            self.guarded("keyframe", self._dispatch, "a keyframe this stage can process")(joined)

    def _dispatch(self, joined: Any) -> None:
        left, right = self._cameras["left"], self._cameras.get("right")
        for name, (_, value) in joined.items.items():
            if name in ("pose",):
                continue
            if value.shape[:2] != (left.height, left.width):
                raise validation.InputError(
                    f"{self._topics[name]}: image {value.shape[1]}x{value.shape[0]} px, expected the "
                    f"CameraInfo's {left.width}x{left.height}"
                )
        header = joined.items[self._streams[0]][0]
        data = {k: v for k, (_, v) in joined.items.items()}
        self.on_keyframe(Keyframe(joined.stamp_ns, header, data, left, right))

    def on_keyframe(self, keyframe: Keyframe) -> None:
        """Process one complete keyframe (override). An exception skips it with one log line."""
        raise NotImplementedError
