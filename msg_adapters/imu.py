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
import struct
from typing import Any

import numpy as np

from msg_adapters.stamps import NS_PER_S, stamp_to_ns

MIN_ACCEL = 0.5  # m/s^2: below this the message holds no specific force (free fall is not a farm robot)
MAX_ACCEL = 16 * 9.80665  # m/s^2
MAX_RATE = np.radians(2000.0)  # rad/s


class ImuMessageError(ValueError):
    """An Imu message that cannot be used as an IMU sample."""


def _vector(v: Any) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _covariance(cov: Any, name: str, topic: str) -> float:
    """The first entry of a checked 3x3 covariance (plain floats: this runs at the IMU's 200-400 Hz)."""
    if len(cov) != 9:
        raise ImuMessageError(f"{topic}: {name} has {len(cov)} values, expected 9 (3x3 row-major)")
    if not all(math.isfinite(c) for c in cov):
        raise ImuMessageError(f"{topic}: {name} is not finite")
    return float(cov[0])


COVARIANCES = ("linear_acceleration_covariance", "angular_velocity_covariance", "orientation_covariance")


def imu_to_numpy(msg: Any, topic: str = "imu") -> tuple[int, np.ndarray, np.ndarray]:
    """(stamp ns, specific force, angular rate) of a ``sensor_msgs/Imu`` (rclpy or rosbags message)."""
    accel, gyro = _vector(msg.linear_acceleration), _vector(msg.angular_velocity)
    covariances = {name: getattr(msg, name) for name in COVARIANCES}
    return _checked(stamp_to_ns(msg.header.stamp), accel, gyro, covariances, topic)


# plain CDR (XCDR1, what rclpy and Fast DDS write) by its encapsulation id: big / little endian
_CDR1_ORDER = {b"\x00\x00": ">", b"\x00\x01": "<"}
_IMU_DOUBLES = 37  # orientation 4, its covariance 9, angular velocity 3 + 9, linear acceleration 3 + 9


def imu_cdr_to_numpy(cdr: bytes, topic: str = "imu") -> tuple[int, np.ndarray, np.ndarray]:
    """:func:`imu_to_numpy` of a serialised ``sensor_msgs/Imu`` (a raw subscription's bytes): the same
    values and checks, read at their CDR offsets (the header's stamp and frame_id, then 37 doubles
    aligned to 8) instead of through an rclpy message of six sub-messages, built for each of the
    200-400 messages a second. Another encapsulation (XCDR2, ...) or a short buffer is deserialised
    by rclpy and read by :func:`imu_to_numpy`."""
    order = _CDR1_ORDER.get(bytes(cdr[:2]))
    if order is not None and len(cdr) >= 16:
        sec, nanosec, chars = struct.unpack_from(order + "iII", cdr, 4)  # stamp; frame_id's length + NUL
        start = 4 + ((12 + chars + 7) & ~7)  # the doubles: aligned to 8 from the end of the 4-byte prefix
        if len(cdr) >= start + 8 * _IMU_DOUBLES:
            v = np.frombuffer(cdr, np.dtype(order + "f8"), _IMU_DOUBLES, start).astype(np.float64)
            covariances = dict(zip(COVARIANCES, (v[28:37], v[16:25], v[4:13]), strict=True))
            return _checked(sec * NS_PER_S + nanosec, v[25:28].copy(), v[13:16].copy(), covariances, topic)
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    return imu_to_numpy(deserialize_message(cdr, Imu), topic)


def _checked(stamp_ns: int, accel: np.ndarray, gyro: np.ndarray, covariances: dict[str, Any],
             topic: str) -> tuple[int, np.ndarray, np.ndarray]:
    for name, vec in (("linear_acceleration", accel), ("angular_velocity", gyro)):
        if not np.all(np.isfinite(vec)):
            raise ImuMessageError(f"{topic}: {name} {vec.tolist()} is not finite")
        if _covariance(covariances[f"{name}_covariance"], f"{name}_covariance", topic) == -1:
            raise ImuMessageError(f"{topic}: {name}_covariance[0] = -1: the message has no {name}")
    _covariance(covariances["orientation_covariance"], "orientation_covariance", topic)
    norm = float(np.linalg.norm(accel))
    if norm < MIN_ACCEL:
        raise ImuMessageError(
            f"{topic}: linear_acceleration has norm {norm:.3g} m/s^2: expected the specific force with "
            "gravity (~9.81 m/s^2 at rest)")
    if norm > MAX_ACCEL or float(np.linalg.norm(gyro)) > MAX_RATE:
        raise ImuMessageError(
            f"{topic}: acceleration {norm:.1f} m/s^2 or angular rate {np.linalg.norm(gyro):.1f} rad/s beyond "
            "a MEMS IMU's range (16 g, 2000 deg/s)")
    return stamp_ns, accel, gyro
