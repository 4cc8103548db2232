"""keyframe_node: stereo ORB visual odometry and keyframe selection (paper III-A).

Subscribes (topics.*; defaults relative, zed/zed_node/...)
  topics.left_image, .right_image    sensor_msgs/Image (or CompressedImage on <topic>/compressed
                                     when `compressed` is true), rectified, mono8/bgr8/bgra8/rgb8
  topics.{left,right}_camera_info    sensor_msgs/CameraInfo (baseline from the right P)
  topics.external_odometry           nav_msgs/Odometry, only when odometry_source = "topic" (the
                                     ego-motion) or "vo+topic" (wheel odometry: VO motion prior and
                                     fallback; a frame waits at most 3 frames for it)
Publishes (every message carries the original left image stamp)
  osiris/odometry                    nav_msgs/Odometry of base_link in odom, every frame (twist in
                                     base_link from the motion since the previous frame)
  osiris/keyframe/{left,right}/image_rect, osiris/keyframe/{left,right}/camera_info
  osiris/keyframe/pose               geometry_msgs/PoseStamped of the left optical frame in odom
  (keyframe bundles: the VO's keyframes and, between them, views for the mapping every
  ``views.min_translation_m`` / ``views.min_rotation_deg``; live, a view waits until the pipeline
  finished the last bundle, heard on topics.pipeline_done: odometry/keyframes.py ViewSelector)
Parameters: :class:`KeyframeNodeConfig` and the stage's ``VOConfig`` (features.*, stereo.*,
tracking.*, keyframes.*, mount.*); config/osiris.yaml lists them with their meaning.
Left/right images are paired by stamp within `sync_tolerance_ms`. Until both CameraInfo
arrived, one warning is logged and pairs wait (only the latest one is kept, and processed
when the CameraInfo arrives). Bad input is logged and skipped; the node keeps running.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from msg_adapters.camera_info import camera_info_to_model
from msg_adapters.compressed import compressed_to_numpy
from msg_adapters.images import image_to_numpy, numpy_to_image
from msg_adapters.imu import imu_cdr_to_numpy
from msg_adapters.poses import matrix_to_odometry, matrix_to_pose_stamped, odometry_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros.lag import LagMeter
from osiris_ros.nodes.base import OsirisNode, run_node
from osiris_ros.nodes.qos import reliable_qos, sensor_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.odometry.external import ExternalOdometry, PoseBuffer
from osiris_ros.odometry.features import to_gray
from osiris_ros.odometry.keyframes import ViewConfig, ViewSelector, body_twist
from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.odometry.vo import MEASURED, StereoVO, VOConfig, VOResult
from osiris_ros.settings import setting
from osiris_ros.sync import NS_PER_S, StampJoiner

#: s a frame waits for IMU samples past its stamp before it goes on without them (and 3 frames at most):
#: live, and with RELIABLE sensors (lock-step replay, where only the bag's last frame has none after it
#: and a loaded machine must not change the result)
IMU_WAIT_S, IMU_WAIT_RELIABLE_S = 0.3, 5.0
#: poses a view may be taken at: measured by the VO (not dead reckoning) or by the odometry topic
VIEW_STATUSES = (*MEASURED, "external")


@dataclass(frozen=True)
class KeyframeTopics:
    left_image: str = topic("left_image", "left rectified image (+ /compressed when compressed)")
    right_image: str = topic("right_image", "right rectified image (+ /compressed when compressed)")
    left_camera_info: str = topic("left_camera_info", "left CameraInfo")
    right_camera_info: str = topic("right_camera_info", "right CameraInfo (baseline from its P)")
    external_odometry: str = topic("external_odometry", "ego-motion source when odometry_source = topic")
    imu: str = topic("imu", "IMU, specific force with gravity (optional): the VO's roll/pitch reference")
    odometry: str = topic("odometry", "output: odometry of base_link in odom, every frame")
    keyframe_left_image: str = topic("keyframe_left_image", "output: left keyframe image")
    keyframe_right_image: str = topic("keyframe_right_image", "output: right keyframe image")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "output: left keyframe CameraInfo")
    keyframe_right_camera_info: str = topic("keyframe_right_camera_info", "output: right keyframe CameraInfo")
    keyframe_pose: str = topic("keyframe_pose", "output: keyframe pose (left optical frame in odom)")
    pipeline_done: str = topic("scene_graph_updated", "stamp of each keyframe bundle the whole pipeline "
                               "finished (views wait for it when live)")


@dataclass(frozen=True)
class KeyframeNodeConfig:
    compressed: bool = setting(False, "subscribe to CompressedImage <topic>/compressed")
    reliable_sensors: bool = setting(False, "RELIABLE sensor QoS (lock-step bag replay)")
    odometry_source: str = setting(
        "vo",
        "ego-motion: our stereo VO, an odometry topic, or VO with that topic (wheel odometry) as its "
        "motion prior and fallback while vision fails",
        choices=("vo", "topic", "vo+topic"),
    )
    odom_frame: str = setting("odom", "world frame of the odometry")
    base_frame: str = setting("base_link", "robot frame of the odometry")
    sync_tolerance_ms: float = setting(5.0, "ms; left and right image stamps paired within it", lo=0)
    odometry_tolerance_ms: float = setting(50.0, "ms; stamp tolerance of the external odometry", lo=0)
    catch_up_lag_ms: float = setting(
        150.0, "ms; a frame the VO reaches this much later than it could (a busy CPU) is tracked by "
        "optical flow alone when it makes no keyframe, so the VO catches up instead of dropping "
        "frames (0 = never; never with reliable_sensors, a replay that drops nothing)", lo=0)
    views: ViewConfig = field(default_factory=ViewConfig)
    topics: KeyframeTopics = field(default_factory=KeyframeTopics)


class KeyframeNode(OsirisNode):
    """Pairs stereo frames, runs StereoVO (or external odometry), publishes odometry and keyframes."""

    CONFIGS = ((KeyframeNodeConfig, ""), (VOConfig, ""))

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("keyframe_node", **kwargs)
        cfg = self.declare_config(KeyframeNodeConfig)
        self.compressed = cfg.compressed
        self.source = cfg.odometry_source
        self.odom_frame, self.base_frame = cfg.odom_frame, cfg.base_frame
        self.vo_cfg = self.declare_config(VOConfig)
        self.mount, self.kf_cfg = self.vo_cfg.mount, self.vo_cfg.keyframes
        # left/right paired by stamp; pairs that come before both CameraInfo are held, not dropped
        self.pairer = StampJoiner(
            ("left", "right"), tolerance_ns=int(cfg.sync_tolerance_ms * 1e6), timeout_ns=NS_PER_S,
            max_pending=30,
        )
        self.infos: list[Any] = [None, None]
        self.vo: StereoVO | None = None
        self.external: ExternalOdometry | None = None
        self._warned_info = False
        self._last_pose: tuple[int, Any] | None = None  # (stamp ns, pose) of the last odometry, for twist
        self.waiting: deque = deque(maxlen=30)  # frames waiting for their odometry or IMU samples
        self.imu_topic: str | None = None
        self._imu_pending: deque = deque(maxlen=4000)  # IMU samples before the VO starts
        self._imu_newest: int | None = None
        self._waiting_since: dict[int, float] = {}  # monotonic s at which a waiting frame came
        self.catch_up_s = 0.0 if cfg.reliable_sensors else cfg.catch_up_lag_ms / 1e3
        self.lag = LagMeter()
        self.caught_up = 0  # frames tracked by flow alone because the VO was behind
        self.views = ViewSelector(cfg.views)
        self.views_live = not cfg.reliable_sensors  # lock-step: the player waits for every bundle

        t = cfg.topics
        sqos, out = sensor_qos(cfg.reliable_sensors), reliable_qos()
        topics = (t.left_image, t.right_image)
        info_topics = (t.left_camera_info, t.right_camera_info)
        self.image_topics = tuple(t + "/compressed" if self.compressed else t for t in topics)
        img_type = CompressedImage if self.compressed else Image
        for side in (0, 1):
            self.create_subscription(img_type, self.image_topics[side], self._image_cb(side), sqos)
            self.create_subscription(CameraInfo, info_topics[side], self._info_cb(side), sqos)
        if self.source in ("topic", "vo+topic"):
            if self.source == "topic":
                self.external = ExternalOdometry(self.mount, self.kf_cfg)
            self.odom_buffer = PoseBuffer(int(cfg.odometry_tolerance_ms * 1e6))
            self.create_subscription(Odometry, t.external_odometry, self._odom_cb, sqos)
        if self.vo_cfg.imu.enabled and self.source != "topic":
            self.imu_topic = t.imu
            self._imu_resolved = self.resolve_topic_name(t.imu)
            # raw: the 200-400 samples a second are read from their CDR bytes (msg_adapters.imu), not
            # built into rclpy messages first (~0.2 CPU-ms each on this project's 2-core machine)
            self.create_subscription(Imu, t.imu, self._imu_cb, sensor_qos(cfg.reliable_sensors, depth=400),
                                     raw=True)
            # a frame the IMU never passes (the end of a bag, an IMU that stopped) goes on without it
            self._imu_wait_s = IMU_WAIT_RELIABLE_S if cfg.reliable_sensors else IMU_WAIT_S
            self.create_timer(0.1, self._release_stale)
        self.pub_odom = self.create_publisher(Odometry, t.odometry, out)
        self.pub_img = [
            self.create_publisher(Image, name, out)
            for name in (t.keyframe_left_image, t.keyframe_right_image)
        ]
        self.pub_info = [
            self.create_publisher(CameraInfo, name, out)
            for name in (t.keyframe_left_camera_info, t.keyframe_right_camera_info)
        ]
        self.pub_pose = self.create_publisher(PoseStamped, t.keyframe_pose, out)
        self._pipeline_done = self.resolve_topic_name(t.pipeline_done)
        if cfg.views.min_translation_m > 0:
            self.create_subscription(Header, t.pipeline_done,
                                     lambda msg: self.views.finished(stamp_to_ns(msg.stamp)), out)

    # -- callbacks ----------------------------------------------------------------------------
    def _info_cb(self, side: int):
        def cb(msg: CameraInfo) -> None:
            self.infos[side] = msg
            self._release_pairs()

        return cb

    def _image_cb(self, side: int):
        def cb(msg: Any) -> None:
            stamp_ns = stamp_to_ns(msg.header.stamp)
            refused = self.pairer.add(("left", "right")[side], stamp_ns, msg, time.monotonic_ns())
            if refused:
                raise ValueError(f"{self.image_topics[side]}: image refused: {refused}")
            self._release_pairs()

        return cb

    def _release_pairs(self) -> None:
        waiting = [s for s, i in zip(("left", "right"), self.infos, strict=True) if i is None]
        if waiting and len(self.pairer) and not self._warned_info:
            self.get_logger().warning(f"no CameraInfo yet for the {' and '.join(waiting)} camera; pairs held")
            self._warned_info = True
        for pair in self.pairer.pop(time.monotonic_ns(), hold=bool(waiting)).released:
            self.guarded("stereo pair", self._on_pair, "a stereo pair VO can track")(
                pair.stamp_ns, pair.items["left"], pair.items["right"]
            )

    def _odom_cb(self, msg: Odometry) -> None:
        self.odom_buffer.add(stamp_to_ns(msg.header.stamp), odometry_to_matrix(msg))
        self._resolve_waiting()

    def _imu_cb(self, cdr: bytes) -> None:
        """One IMU sample (serialised) to the VO (held until it starts); a bad message raises, the guard
        logs it."""
        stamp_ns, accel, gyro = imu_cdr_to_numpy(cdr, self._imu_resolved)
        if self._imu_newest is not None and stamp_ns <= self._imu_newest:
            raise ValueError(f"{self._imu_resolved}: IMU stamp {stamp_ns} ns not after the previous one")
        if self.vo is None:
            self._imu_pending.append((stamp_ns, accel, gyro))
        else:
            self.vo.add_imu(stamp_ns, accel, gyro)
        self._imu_newest = stamp_ns
        self._resolve_waiting()

    def _release_stale(self) -> None:
        since = self._waiting_since.get(self.waiting[0][0], 0.0) if self.waiting else None
        if since is not None and time.monotonic() - since > self._imu_wait_s:
            self._resolve_waiting(stale=True)

    def unconnected_inputs(self) -> list[str]:
        """The IMU is optional: a camera without one (or a bag without it) is ready without it."""
        return [t for t in super().unconnected_inputs() if t != getattr(self, "_imu_resolved", None)]

    # -- processing ---------------------------------------------------------------------------
    def _on_pair(self, stamp_ns: int, left: Any, right: Any) -> None:
        try:
            # the right image is decoded when it is needed (VO keyframes, start, re-initialisation;
            # published keyframes): most frames are tracked on the left image alone
            imgs = [self._decode(left, self.image_topics[0]),
                    _Decoded(self._decode, right, self.image_topics[1])]
            if self.source != "vo" or self._imu_newest is not None:
                self.waiting.append((stamp_ns, left, right, imgs))
                self._waiting_since[stamp_ns] = time.monotonic()
                self._resolve_waiting()
                return
        except ValueError as exc:  # adapters raise ValueError subclasses naming the input
            self._skip(stamp_ns, left, exc)
            return
        self._run_vo(stamp_ns, left, right, imgs, None)

    def _skip(self, stamp_ns: int, left: Any, exc: Exception) -> None:
        fmt = getattr(left, "format", None) or getattr(left, "encoding", "?")
        self.get_logger().error(
            f"skipping stereo pair at {stamp_ns} ns on {self.image_topics[0]} ({fmt}): {exc}"
        )

    def _run_vo(self, stamp_ns: int, left: Any, right: Any, imgs: list, odom_base: Any) -> None:
        """StereoVO on one pair (with the wheel-odometry base pose at its stamp, when fused)."""
        try:
            if self.vo is None:
                self.vo = self._make_vo()
                while self._imu_pending:
                    self.vo.add_imu(*self._imu_pending.popleft())
            behind = self.catch_up_s > 0 and self.lag.update(stamp_ns, time.monotonic_ns()) > self.catch_up_s
            result = self.vo.process(stamp_ns, to_gray(imgs[0]), lambda: to_gray(imgs[1].get()), odom_base,
                                     flow_only=behind)
        except ValueError as exc:  # the VO raises ValueError naming the input
            self._skip(stamp_ns, left, exc)
            return
        if behind and result.flow_only:
            self.caught_up += 1
            if self.caught_up in (1, 10, 100) or self.caught_up % 1000 == 0:
                self.get_logger().warning(
                    f"VO behind the camera by more than {self.catch_up_s * 1e3:.0f} ms: {self.caught_up} "
                    "frames tracked by optical flow alone so far (CPU short for ORB on every frame)")
        self._publish(result, left, right, imgs)

    def _make_vo(self) -> StereoVO:
        lmodel, rmodel = (camera_info_to_model(i) for i in self.infos)
        cam = StereoCamera.from_projections(lmodel.P, rmodel.P, lmodel.width, lmodel.height)
        self.get_logger().info(
            f"stereo {cam.width}x{cam.height} fx={cam.fx:.1f} baseline={cam.baseline:.4f} m; VO started"
        )
        return StereoVO(cam, self.vo_cfg)

    def _decode(self, msg: Any, topic: str) -> Any:
        img = compressed_to_numpy(msg, topic) if self.compressed else image_to_numpy(msg)
        info = self.infos[0]
        if img.shape[:2] != (info.height, info.width):
            raise ValueError(
                f"{topic}: image {img.shape[1]}x{img.shape[0]} != CameraInfo {info.width}x{info.height}"
            )
        return img

    def _resolve_waiting(self, stale: bool = False) -> None:
        """Release the waiting frames whose odometry (topic sources) and IMU samples are there; with
        `stale`, the first frame goes on without the IMU samples it waited for (_imu_wait_s)."""
        newest = self.odom_buffer.newest() if self.source != "vo" else None
        while self.waiting:
            stamp_ns, left, right, imgs = self.waiting[0]
            late = self.source != "topic" and len(self.waiting) > 3  # VO does not wait for ever
            T = None
            if self.source != "vo":
                T = self.odom_buffer.lookup(stamp_ns)
                if T is None and (newest is None or newest < stamp_ns) and not late:
                    return  # odometry for this frame not there yet
            if self.imu_topic is not None and self._imu_newest is not None and self._imu_newest < stamp_ns \
                    and not (late or stale):
                return  # the IMU samples up to this frame not there yet
            stale = False
            self.waiting.popleft()
            self._waiting_since.pop(stamp_ns, None)
            if self.source == "vo":
                self._run_vo(stamp_ns, left, right, imgs, None)
                continue
            if self.source == "vo+topic":
                self._run_vo(stamp_ns, left, right, imgs, T)  # without a prior when T is None
                continue
            if T is None:
                self.get_logger().warning(f"no odometry within tolerance for frame {stamp_ns} ns; skipped")
                continue
            self._publish(self.external.process(stamp_ns, T), left, right, imgs)

    def _publish(self, r: VOResult, left: Any, right: Any, imgs: list) -> None:
        if r.status == "lost":
            self.get_logger().warning(f"frame {r.stamp_ns}: tracking lost (dead reckoning)")
        stamp = left.header.stamp
        odom = matrix_to_odometry(r.pose_base, stamp, self.odom_frame, self.base_frame)
        if self._last_pose is not None:
            v, w = body_twist(self._last_pose[1], r.pose_base, (r.stamp_ns - self._last_pose[0]) * 1e-9)
            lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
            lin.x, lin.y, lin.z = (float(x) for x in v)
            ang.x, ang.y, ang.z = (float(x) for x in w)
        self._last_pose = (r.stamp_ns, r.pose_base)
        if r.is_keyframe or (r.status in VIEW_STATUSES and self.views.due(r.pose_cam)
                             and self.views.ready(self.views_live and self._pipeline_listens())):
            self._publish_keyframe(r, left, right, imgs, stamp)
            self.views.published(r.stamp_ns, r.pose_cam)
        # odometry last: it is the lock-step acknowledgement, so the keyframe (if any) is out first
        self.pub_odom.publish(odom)

    def _pipeline_listens(self) -> bool:
        """Whether something publishes topics.pipeline_done (the pipeline's end, scene_graph_node)."""
        return self.count_publishers(self._pipeline_done) > 0

    def _publish_keyframe(self, r: VOResult, left: Any, right: Any, imgs: list, stamp: Any) -> None:
        if self.compressed:  # both decoded before any part of the keyframe goes out
            arrays = (imgs[0], imgs[1].get())
        for side, msg in ((0, left), (1, right)):
            if self.compressed:
                img = arrays[side]
                enc = "mono8" if img.ndim == 2 else ("bgra8" if img.shape[2] == 4 else "bgr8")
                out = numpy_to_image(img, enc, msg.header)
            else:
                out = msg
            out.header.stamp = stamp
            info = self.infos[side]
            info.header.stamp = stamp
            self.pub_img[side].publish(out)
            self.pub_info[side].publish(info)
        self.pub_pose.publish(matrix_to_pose_stamped(r.pose_cam, stamp, self.odom_frame))


class _Decoded:
    """An image message decoded on first use (then kept); decoding errors raise there."""

    def __init__(self, decode, msg: Any, topic: str) -> None:
        self._decode, self._msg, self._topic = decode, msg, topic
        self._img: Any = None

    def get(self) -> Any:
        if self._img is None:
            self._img = self._decode(self._msg, self._topic)
        return self._img


def main(args=None) -> None:
    run_node(KeyframeNode, args)


if __name__ == "__main__":
    main()
