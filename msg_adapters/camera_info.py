"""``sensor_msgs/CameraInfo`` <-> :class:`CameraModel` (pinhole intrinsics, distortion, size, frame).

Accepts ROS 2 field names (``k``, ``p``, ``d``, ``r``) and ROS 1 ones (``K``, ``P``, ``D``, ``R``)
as rosbags deserialises them from ``.bag`` files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class CameraModel:
    """Rectified pinhole camera: ``K`` 3x3, ``P`` 3x4 (``P[0,3] = -fx * baseline`` on a right camera)."""

    width: int
    height: int
    K: np.ndarray
    P: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = "plumb_bob"
    frame_id: str = ""
    R: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.P = np.asarray(self.P, dtype=np.float64).reshape(3, 4)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.D = np.asarray(self.D, dtype=np.float64).reshape(-1)

    @property
    def fx(self) -> float:
        return float(self.P[0, 0])

    @property
    def fy(self) -> float:
        return float(self.P[1, 1])

    @property
    def cx(self) -> float:
        return float(self.P[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P[1, 2])


def _field(msg: Any, name: str) -> Any:
    value = getattr(msg, name, None)
    if value is None:
        value = getattr(msg, name.upper(), None)
    if value is None:
        raise ValueError(f"CameraInfo: message {type(msg).__name__} has no field {name!r} / {name.upper()!r}")
    return value


def camera_info_to_model(msg: Any) -> CameraModel:
    """CameraInfo (rclpy or rosbags, ROS 1 or 2) -> :class:`CameraModel`."""
    K = np.asarray(_field(msg, "k"), dtype=np.float64)
    P = np.asarray(_field(msg, "p"), dtype=np.float64)
    if K.size != 9 or P.size != 12:
        raise ValueError(f"CameraInfo: K must have 9 and P 12 values, got {K.size} and {P.size}")
    if P[0] == 0.0 and K[0] != 0.0:  # uncalibrated P: the rectified camera is the raw one
        P = np.hstack([K.reshape(3, 3), np.zeros((3, 1))]).reshape(-1)
    return CameraModel(
        width=int(msg.width),
        height=int(msg.height),
        K=K,
        P=P,
        D=np.asarray(_field(msg, "d"), dtype=np.float64),
        distortion_model=str(msg.distortion_model),
        frame_id=str(msg.header.frame_id),
        R=np.asarray(_field(msg, "r"), dtype=np.float64),
    )


def model_to_camera_info(model: CameraModel, header: Any = None) -> Any:
    """:class:`CameraModel` -> rclpy ``sensor_msgs.msg.CameraInfo`` (frame from ``header`` if given)."""
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo()
    if header is not None:
        msg.header = header
    else:
        msg.header.frame_id = model.frame_id
    msg.width, msg.height = int(model.width), int(model.height)
    msg.distortion_model = model.distortion_model
    msg.d = [float(x) for x in model.D]
    msg.k = [float(x) for x in model.K.reshape(-1)]
    msg.r = [float(x) for x in model.R.reshape(-1)]
    msg.p = [float(x) for x in model.P.reshape(-1)]
    return msg


def stereo_baseline(right: Any) -> float:
    """Baseline in metres from the right camera's ``P`` (``P[0,3] = -fx * B``): ``-P[0,3] / P[0,0]``."""
    model = right if isinstance(right, CameraModel) else camera_info_to_model(right)
    if model.P[0, 0] == 0.0:
        raise ValueError(f"stereo_baseline: camera {model.frame_id!r} has fx = 0 in P (uncalibrated)")
    return float(-model.P[0, 3] / model.P[0, 0])
