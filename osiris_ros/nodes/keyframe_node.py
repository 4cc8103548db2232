"""keyframe_node: stereo ORB visual odometry and keyframe selection (paper III-A).

Subscribes
  <left_topic>, <right_topic>        sensor_msgs/Image (or CompressedImage on <topic>/compressed
                                     when `compressed` is true), rectified, mono8/bgr8/bgra8/rgb8
  <left_info_topic>, <right_info_topic>  sensor_msgs/CameraInfo (baseline from the right P)
  <odometry_topic>                   nav_msgs/Odometry, only when odometry_source = "topic"
Publishes (every message carries the original left image stamp)
  /osiris/odometry                   nav_msgs/Odometry of base_link in odom, every frame (twist in
                                     base_link from the motion since the previous frame)
  /osiris/keyframe/{left,right}/image_rect, /osiris/keyframe/{left,right}/camera_info
  /osiris/keyframe/pose              geometry_msgs/PoseStamped of the left optical frame in odom
Parameters: see config/osiris.yaml (keyframe_node section) and declare calls below.
Left/right images are paired by stamp within `sync_tolerance_ms`. Until both CameraInfo
arrived, one warning is logged and pairs wait (only the latest one is kept, and processed
when the CameraInfo arrives). Bad input is logged and skipped; the node keeps running.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from msg_adapters.camera_info import camera_info_to_model
from msg_adapters.compressed import compressed_to_numpy
from msg_adapters.images import image_to_numpy, numpy_to_image
from msg_adapters.poses import matrix_to_odometry, matrix_to_pose_stamped, odometry_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros.nodes.base import OsirisNode, run_node
from osiris_ros.nodes.qos import reliable_qos, sensor_qos
from osiris_ros.odometry.external import ExternalOdometry, PoseBuffer
from osiris_ros.odometry.features import FeatureConfig, to_gray
from osiris_ros.odometry.keyframes import KeyframeConfig, body_twist
from osiris_ros.odometry.stereo import StereoCamera, StereoConfig
from osiris_ros.odometry.sync import StampPairer
from osiris_ros.odometry.vo import StereoVO, VOConfig, VOResult
from osiris_ros.odometry.world import MountConfig

ZED = "/zed/zed_node"


class KeyframeNode(OsirisNode):
    """Pairs stereo frames, runs StereoVO (or external odometry), publishes odometry and keyframes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("keyframe_node", **kwargs)
        p = self.param
        self.compressed = bool(p("compressed", False, "subscribe to CompressedImage <topic>/compressed"))
        reliable = bool(p("reliable_sensors", False, "RELIABLE sensor QoS (lock-step bag replay)"))
        self.source = str(p("odometry_source", "vo", "vo | topic"))
        if self.source not in ("vo", "topic"):
            raise ValueError(f"odometry_source must be 'vo' or 'topic', got {self.source!r}")
        self.odom_frame = str(p("odom_frame", "odom"))
        self.base_frame = str(p("base_frame", "base_link"))
        m, k, f, st, vo = MountConfig(), KeyframeConfig(), FeatureConfig(), StereoConfig(), VOConfig()
        self.mount = MountConfig(
            camera_height=float(p("camera_height", m.camera_height, "m, left camera above the ground")),
            camera_pitch_deg=float(p("camera_pitch_deg", m.camera_pitch_deg, "deg, positive looking down")),
            camera_roll_deg=float(p("camera_roll_deg", m.camera_roll_deg, "deg about the forward axis")),
            estimate_ground=bool(p("estimate_ground", m.estimate_ground, "fit the ground plane at start")),
        )
        self.kf_cfg = KeyframeConfig(
            min_translation_m=float(p("keyframe_translation_m", k.min_translation_m, "m of camera travel")),
            min_rotation_deg=float(p("keyframe_rotation_deg", k.min_rotation_deg, "deg of camera rotation")),
            min_tracked_ratio=float(
                p("keyframe_tracked_ratio", k.min_tracked_ratio, "tracked / tracked just after the keyframe")
            ),
        )
        self.vo_cfg = VOConfig(
            features=FeatureConfig(
                n_features=int(p("orb_features", f.n_features, "ORB keypoints per image")),
                fast_threshold=int(p("orb_fast_threshold", f.fast_threshold, "FAST threshold, grey levels")),
            ),
            stereo=StereoConfig(
                max_depth_baselines=float(
                    p("max_depth_baselines", st.max_depth_baselines, "farthest stereo point, in baselines")
                )
            ),
            keyframes=self.kf_cfg,
            mount=self.mount,
            local_map_keyframes=int(
                p("local_map_keyframes", vo.local_map_keyframes, "keyframes whose points are tracked")
            ),
        )
        self.pairer = StampPairer(int(float(p("sync_tolerance_ms", 5.0)) * 1e6))
        self.infos: list[Any] = [None, None]
        self.vo: StereoVO | None = None
        self.external: ExternalOdometry | None = None
        self._warned_info = False
        self._held: tuple | None = None
        self._last_pose: tuple[int, Any] | None = None  # (stamp ns, pose) of the last odometry, for twist

        sqos, out = sensor_qos(reliable), reliable_qos()
        topics = (
            str(p("left_topic", f"{ZED}/left/image_rect_color")),
            str(p("right_topic", f"{ZED}/right/image_rect_color")),
        )
        info_topics = (
            str(p("left_info_topic", f"{ZED}/left/camera_info")),
            str(p("right_info_topic", f"{ZED}/right/camera_info")),
        )
        self.image_topics = tuple(t + "/compressed" if self.compressed else t for t in topics)
        img_type = CompressedImage if self.compressed else Image
        for side in (0, 1):
            self.create_subscription(img_type, self.image_topics[side], self._image_cb(side), sqos)
            self.create_subscription(CameraInfo, info_topics[side], self._info_cb(side), sqos)
        odom_topic = str(p("odometry_topic", f"{ZED}/odom", "ego-motion source when odometry_source = topic"))
        tol = int(float(p("odometry_tolerance_ms", 50.0, "stamp tolerance of that odometry")) * 1e6)
        if self.source == "topic":
            self.external = ExternalOdometry(self.mount, self.kf_cfg)
            self.odom_buffer = PoseBuffer(tol)
            self.waiting: deque = deque(maxlen=30)
            self.create_subscription(Odometry, odom_topic, self._odom_cb, sqos)
        prefix = str(p("output_prefix", "/osiris")).rstrip("/")
        self.pub_odom = self.create_publisher(Odometry, f"{prefix}/odometry", out)
        self.pub_img = [
            self.create_publisher(Image, f"{prefix}/keyframe/{s}/image_rect", out) for s in ("left", "right")
        ]
        self.pub_info = [
            self.create_publisher(CameraInfo, f"{prefix}/keyframe/{s}/camera_info", out)
            for s in ("left", "right")
        ]
        self.pub_pose = self.create_publisher(PoseStamped, f"{prefix}/keyframe/pose", out)

    # -- callbacks ----------------------------------------------------------------------------
    def _info_cb(self, side: int):
        def cb(msg: CameraInfo) -> None:
            self.infos[side] = msg
            if self._held is not None and None not in self.infos:
                held, self._held = self._held, None
                self._on_pair(*held)

        return cb

    def _image_cb(self, side: int):
        def cb(msg: Any) -> None:
            pair = self.pairer.add(side, stamp_to_ns(msg.header.stamp), msg)
            if pair is not None:
                self._on_pair(*pair)

        return cb

    def _odom_cb(self, msg: Odometry) -> None:
        self.odom_buffer.add(stamp_to_ns(msg.header.stamp), odometry_to_matrix(msg))
        self._resolve_external()

    # -- processing ---------------------------------------------------------------------------
    def _on_pair(self, stamp_ns: int, left: Any, right: Any) -> None:
        if self.infos[0] is None or self.infos[1] is None:
            if not self._warned_info:
                missing = [s for s, i in zip(("left", "right"), self.infos, strict=True) if i is None]
                self.get_logger().warning(
                    f"no CameraInfo yet for the {' and '.join(missing)} camera; waiting"
                )
                self._warned_info = True
            self._held = (stamp_ns, left, right)  # the latest pair is processed once both arrived
            return
        try:
            imgs = [self._decode(m, self.image_topics[s]) for s, m in ((0, left), (1, right))]
            if self.source == "topic":
                self.waiting.append((stamp_ns, left, right, imgs))
                self._resolve_external()
                return
            if self.vo is None:
                self.vo = self._make_vo()
            result = self.vo.process(stamp_ns, to_gray(imgs[0]), to_gray(imgs[1]))
        except ValueError as exc:  # adapters and VO raise ValueError subclasses naming the input
            fmt = getattr(left, "format", None) or getattr(left, "encoding", "?")
            self.get_logger().error(
                f"skipping stereo pair at {stamp_ns} ns on {self.image_topics[0]} ({fmt}): {exc}"
            )
            return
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

    def _resolve_external(self) -> None:
        newest = self.odom_buffer.newest()
        while self.waiting:
            stamp_ns, left, right, imgs = self.waiting[0]
            T = self.odom_buffer.lookup(stamp_ns)
            if T is None and (newest is None or newest < stamp_ns):
                return  # odometry for this frame not there yet
            self.waiting.popleft()
            if T is None:
                self.get_logger().warning(f"no odometry within tolerance for frame {stamp_ns} ns; skipped")
                continue
            self._publish(self.external.process(stamp_ns, T), left, right, imgs)

    def _publish(self, r: VOResult, left: Any, right: Any, imgs: list) -> None:
        if r.status == "lost":
            self.get_logger().warning(f"frame {r.stamp_ns}: tracking lost, map re-initialised")
        stamp = left.header.stamp
        odom = matrix_to_odometry(r.pose_base, stamp, self.odom_frame, self.base_frame)
        if self._last_pose is not None:
            v, w = body_twist(self._last_pose[1], r.pose_base, (r.stamp_ns - self._last_pose[0]) * 1e-9)
            lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
            lin.x, lin.y, lin.z = (float(x) for x in v)
            ang.x, ang.y, ang.z = (float(x) for x in w)
        self._last_pose = (r.stamp_ns, r.pose_base)
        self.pub_odom.publish(odom)
        if not r.is_keyframe:
            return
        for side, msg in ((0, left), (1, right)):
            if self.compressed:
                img = imgs[side]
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


def main(args=None) -> None:
    run_node(KeyframeNode, args)


if __name__ == "__main__":
    main()
