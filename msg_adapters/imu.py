"""``sensor_msgs/Imu`` -> (stamp ns, specific force (3,) m/s^2, angular rate (3,) rad/s), checked.

The accelerometer's ``linear_acceleration`` is the specific force, gravity included (REP 145; the ZED
wrapper's ``imu/data``): +9.81 m/s^2 along the IMU's up axis at rest. The orientation field is not
read (the ZED's own fusion; -1 in ``orientation_covariance[0]`` means none). A message is refused with
:class:`ImuMessageError` (a ValueError naming the topic and the field) when a value is not finite,
a covariance is not 9 values, the acceleration or angular rate is marked absent (covariance[0] = -1),
the acceleration is (near) zero (a driver's placeholder before the sensor runs) or beyond what a MEMS
IMU measures (16 g, 2000 deg/s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from msg_adapters.stamps import stamp_to_ns

MIN_ACCEL = 0.5  # m/s^2: below this the message holds no specific force (free fall is not a farm robot)
MAX_ACCEL = 16 * 9.80665  # m/s^2
MAX_RATE = np.radians(2000.0)  # rad/s


class ImuMessageError(ValueError):
    """An Imu message that cannot be used as an IMU sample."""


def _vector(v: Any) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _covariance(msg: Any, name: str, topic: str) -> float:
    """The first entry of a checked 3x3 covariance (plain floats: this runs at the IMU's 200-400 Hz)."""
    cov = getattr(msg, name)
    if len(cov) != 9:
        raise ImuMessageError(f"{topic}: {name} has {len(cov)} values, expected 9 (3x3 row-major)")
    if not all(math.isfinite(c) for c in cov):
        raise ImuMessageError(f"{topic}: {name} is not finite")
    return float(cov[0])


def imu_to_numpy(msg: Any, topic: str = "imu") -> tuple[int, np.ndarray, np.ndarray]:
    """(stamp ns, specific force, angular rate) of a ``sensor_msgs/Imu`` (rclpy or rosbags message)."""
    accel, gyro = _vector(msg.linear_acceleration), _vector(msg.angular_velocity)
    for name, vec in (("linear_acceleration", accel), ("angular_velocity", gyro)):
        if not np.all(np.isfinite(vec)):
            raise ImuMessageError(f"{topic}: {name} {vec.tolist()} is not finite")
        if _covariance(msg, f"{name}_covariance", topic) == -1:
            raise ImuMessageError(f"{topic}: {name}_covariance[0] = -1: the message has no {name}")
    _covariance(msg, "orientation_covariance", topic)
    norm = float(np.linalg.norm(accel))
    if norm < MIN_ACCEL:
        raise ImuMessageError(
            f"{topic}: linear_acceleration has norm {norm:.3g} m/s^2: expected the specific force with "
            "gravity (~9.81 m/s^2 at rest)")
    if norm > MAX_ACCEL or float(np.linalg.norm(gyro)) > MAX_RATE:
        raise ImuMessageError(
            f"{topic}: acceleration {norm:.1f} m/s^2 or angular rate {np.linalg.norm(gyro):.1f} rad/s beyond "
            "a MEMS IMU's range (16 g, 2000 deg/s)")
    return stamp_to_ns(msg.header.stamp), accel, gyro
