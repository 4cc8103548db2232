"""ROS 2 bag writer for synthetic ZED 2i runs (rosbags, mcap or sqlite3 storage, Jazzy typestore).

Topics (ZED ROS 2 wrapper names), all stamped with the frame's capture time:
  /zed/zed_node/left/image_rect_color             sensor_msgs/msg/Image, bgra8       (raw mode)
  /zed/zed_node/right/image_rect_color            sensor_msgs/msg/Image, bgra8
  /zed/zed_node/left/image_rect_color/compressed  sensor_msgs/msg/CompressedImage    (--compressed;
  /zed/zed_node/right/image_rect_color/compressed   format "bgra8; jpeg compressed bgr8", as
                                                    compressed_image_transport writes it)
  /zed/zed_node/left/camera_info    sensor_msgs/msg/CameraInfo, frame zed_left_camera_optical_frame
  /zed/zed_node/right/camera_info   sensor_msgs/msg/CameraInfo, frame zed_right_camera_optical_frame,
                                    P[0,3] = -fx * baseline
  /zed/zed_node/imu/data            sensor_msgs/msg/Imu, frame zed_imu_link, specific force (gravity
                                    included) and angular rate, no orientation (covariance[0] = -1);
                                    at the profile's IMU rate (sim/imu.py), when the profile has an IMU
  /ground_truth/odom                nav_msgs/msg/Odometry, odom -> base_link, twist in base_link
  /tf_static                        tf2_msgs/msg/TFMessage (once), the ZED wrapper's tree:
                                    base_link -> zed_left_camera_frame -> left optical -> right optical,
                                    zed_left_camera_frame -> zed_imu_link (with an IMU)
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from osiris_ros.odometry.world import R_BASE_OPTICAL
from osiris_ros.sim.camera import LEFT_FRAME, RIGHT_FRAME, StereoCamera, T_left_right
from osiris_ros.sim.imu import CAMERA_FRAME, IMU_FRAME

ZED_PREFIX = "/zed/zed_node"
IMU_TOPIC = f"{ZED_PREFIX}/imu/data"
GT_ODOM_TOPIC = "/ground_truth/odom"
COMPRESSED_FORMAT = "bgra8; jpeg compressed bgr8"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_NO_TIME = QosTime(0, 0)
#: /tf_static is offered latched (RELIABLE + TRANSIENT_LOCAL, depth 1), as tf2's static broadcaster does
LATCHED = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    _NO_TIME,
    _NO_TIME,
    QosLiveliness.AUTOMATIC,
    _NO_TIME,
    False,
)


def image_topics(compressed: bool) -> tuple[str, str]:
    suffix = "/compressed" if compressed else ""
    return (f"{ZED_PREFIX}/left/image_rect_color{suffix}", f"{ZED_PREFIX}/right/image_rect_color{suffix}")


def _header(stamp_ns: int, frame_id: str):
    t = TYPESTORE.types
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9)),
        frame_id=frame_id,
    )


def _pose_msgs(T: np.ndarray):
    t = TYPESTORE.types
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
    return (
        t["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


class ZedBagWriter:
    """Context manager writing synthetic stereo frames + ground-truth odometry to a rosbag2 directory."""

    def __init__(
        self,
        path: str | Path,
        camera: StereoCamera,
        T_base_left: np.ndarray,
        storage: str = "mcap",
        compressed: bool = True,
        jpeg_quality: int = 90,
        T_camera_imu: np.ndarray | None = None,
    ) -> None:
        """`T_camera_imu`: the IMU in zed_left_camera_frame; with it the bag has an IMU topic."""
        if storage not in STORAGES:
            raise ValueError(f"bag storage {storage!r}: expected one of {sorted(STORAGES)}")
        self.path = Path(path)
        self.camera = camera
        self.T_base_left = T_base_left
        self.compressed = compressed
        self.jpeg_quality = int(jpeg_quality)
        self.T_camera_imu = T_camera_imu
        self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self.counts: dict[str, int] = {}

    def __enter__(self) -> ZedBagWriter:
        self.writer.open()
        types = TYPESTORE.types
        img_type = "sensor_msgs/msg/CompressedImage" if self.compressed else "sensor_msgs/msg/Image"
        left, right = image_topics(self.compressed)
        self.conn = {}
        for topic, msgtype in (
            (left, img_type),
            (right, img_type),
            (f"{ZED_PREFIX}/left/camera_info", "sensor_msgs/msg/CameraInfo"),
            (f"{ZED_PREFIX}/right/camera_info", "sensor_msgs/msg/CameraInfo"),
            (GT_ODOM_TOPIC, "nav_msgs/msg/Odometry"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
            *(((IMU_TOPIC, "sensor_msgs/msg/Imu"),) if self.T_camera_imu is not None else ()),
        ):
            qos = (LATCHED,) if topic == "/tf_static" else ()
            self.conn[topic] = self.writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=qos
            )
        self._topics = (left, right)
        self._types = types
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()

    def _write(self, topic: str, stamp_ns: int, msg, msgtype: str) -> None:
        self.writer.write(self.conn[topic], stamp_ns, TYPESTORE.serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def camera_info(self, stamp_ns: int, right: bool):
        c = self.camera
        t = self._types
        return t["sensor_msgs/msg/CameraInfo"](
            header=_header(stamp_ns, RIGHT_FRAME if right else LEFT_FRAME),
            height=c.height,
            width=c.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=c.K.ravel(),
            r=np.eye(3).ravel(),
            p=c.P(right).ravel(),
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    def _image(self, stamp_ns: int, bgr: np.ndarray, frame: str):
        t = self._types
        header = _header(stamp_ns, frame)
        if self.compressed:
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            return t["sensor_msgs/msg/CompressedImage"](
                header=header, format=COMPRESSED_FORMAT, data=buf.ravel()
            )
        bgra = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
        h, w = bgra.shape[:2]
        return t["sensor_msgs/msg/Image"](
            header=header, height=h, width=w, encoding="bgra8", is_bigendian=0, step=w * 4, data=bgra.ravel()
        )

    def write_static_tf(self, stamp_ns: int) -> None:
        t = self._types
        tfs = []
        T_camera_optical = np.eye(4)
        T_camera_optical[:3, :3] = R_BASE_OPTICAL
        chain = [
            ("base_link", CAMERA_FRAME, self.T_base_left @ np.linalg.inv(T_camera_optical)),
            (CAMERA_FRAME, LEFT_FRAME, T_camera_optical),
            (LEFT_FRAME, RIGHT_FRAME, T_left_right(self.camera.baseline)),
        ]
        if self.T_camera_imu is not None:
            chain.append((CAMERA_FRAME, IMU_FRAME, self.T_camera_imu))
        for parent, child, T in chain:
            trans, rot = _pose_msgs(T)
            tfs.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=_header(stamp_ns, parent),
                    child_frame_id=child,
                    transform=t["geometry_msgs/msg/Transform"](translation=trans, rotation=rot),
                )
            )
        self._write(
            "/tf_static", stamp_ns, t["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage"
        )

    def write_frame(
        self,
        stamp_ns: int,
        left_bgr: np.ndarray,
        right_bgr: np.ndarray,
        T_odom_base: np.ndarray,
        v_body: np.ndarray,
        w_body: np.ndarray,
    ) -> None:
        """One stereo frame: both images, both camera infos and the ground-truth odometry, one stamp."""
        img_type = "sensor_msgs/msg/CompressedImage" if self.compressed else "sensor_msgs/msg/Image"
        for topic, img, frame in (
            (self._topics[0], left_bgr, LEFT_FRAME),
            (self._topics[1], right_bgr, RIGHT_FRAME),
        ):
            self._write(topic, stamp_ns, self._image(stamp_ns, img, frame), img_type)
        for side, right in (("left", False), ("right", True)):
            self._write(
                f"{ZED_PREFIX}/{side}/camera_info",
                stamp_ns,
                self.camera_info(stamp_ns, right),
                "sensor_msgs/msg/CameraInfo",
            )
        t = self._types
        pos, rot = _pose_msgs(T_odom_base)
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=pos.x, y=pos.y, z=pos.z), orientation=rot
        )
        cov = np.diag([1e-6] * 6).ravel()
        twist = t["geometry_msgs/msg/Twist"](
            linear=t["geometry_msgs/msg/Vector3"](x=float(v_body[0]), y=float(v_body[1]), z=float(v_body[2])),
            angular=t["geometry_msgs/msg/Vector3"](
                x=float(w_body[0]), y=float(w_body[1]), z=float(w_body[2])
            ),
        )
        odom = t["nav_msgs/msg/Odometry"](
            header=_header(stamp_ns, "odom"),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
        )
        self._write(GT_ODOM_TOPIC, stamp_ns, odom, "nav_msgs/msg/Odometry")

    def write_imu(self, stamp_ns: int, accel: np.ndarray, gyro: np.ndarray, accel_sigma: float,
                  gyro_sigma: float) -> None:
        """One IMU sample as the ZED wrapper's sensor_msgs/Imu (no orientation: covariance[0] = -1)."""
        t = self._types
        vec = t["geometry_msgs/msg/Vector3"]
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        msg = t["sensor_msgs/msg/Imu"](
            header=_header(stamp_ns, IMU_FRAME),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=vec(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
            angular_velocity_covariance=np.diag([gyro_sigma**2] * 3).ravel(),
            linear_acceleration=vec(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
            linear_acceleration_covariance=np.diag([accel_sigma**2] * 3).ravel(),
        )
        self._write(IMU_TOPIC, stamp_ns, msg, "sensor_msgs/msg/Imu")
