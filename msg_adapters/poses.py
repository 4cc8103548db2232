"""Pose / PoseStamped / Odometry / Transform(Stamped) <-> 4x4 homogeneous matrices.

Quaternions are ROS's (x, y, z, w), normalised on the way in; matrices must be rigid
(orthonormal rotation, last row 0 0 0 1) on the way out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters.stamps import make_header

_RIGID_TOL = 1e-5


def quaternion_to_rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Unit quaternion (normalised here) -> 3x3 rotation matrix (scipy ``Rotation``)."""
    q = np.array([x, y, z, w], dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has zero or non-finite norm")
    return Rotation.from_quat(q / n).as_matrix()


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (x, y, z, w) with w >= 0 (scipy ``Rotation``)."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True)


def _check_rigid(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose matrix must be 4x4, got shape {T.shape}")
    R = T[:3, :3]
    if (
        not np.all(np.isfinite(T))
        or not np.allclose(R @ R.T, np.eye(3), atol=_RIGID_TOL)
        or not np.allclose(T[3], [0, 0, 0, 1], atol=_RIGID_TOL)
        or np.linalg.det(R) < 0
    ):
        raise ValueError(
            "pose matrix is not a rigid transform (rotation not orthonormal or last row != 0 0 0 1)"
        )
    return T


def _matrix(translation: Any, rotation: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(rotation.x, rotation.y, rotation.z, rotation.w)
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


def pose_to_matrix(pose: Any) -> np.ndarray:
    """``geometry_msgs/Pose`` -> 4x4."""
    return _matrix(pose.position, pose.orientation)


def transform_to_matrix(transform: Any) -> np.ndarray:
    """``geometry_msgs/Transform`` -> 4x4."""
    return _matrix(transform.translation, transform.rotation)


def pose_stamped_to_matrix(msg: Any) -> np.ndarray:
    """``geometry_msgs/PoseStamped`` -> 4x4 (the pose of the body in ``msg.header.frame_id``)."""
    return pose_to_matrix(msg.pose)


def odometry_to_matrix(msg: Any) -> np.ndarray:
    """``nav_msgs/Odometry`` -> 4x4 pose of ``child_frame_id`` in ``header.frame_id``."""
    return pose_to_matrix(msg.pose.pose)


def transform_stamped_to_matrix(msg: Any) -> np.ndarray:
    """``geometry_msgs/TransformStamped`` -> 4x4 (``child_frame_id`` in ``header.frame_id``)."""
    return transform_to_matrix(msg.transform)


def matrix_to_pose(T: np.ndarray) -> Any:
    """4x4 -> rclpy ``geometry_msgs.msg.Pose``."""
    from geometry_msgs.msg import Point, Pose, Quaternion

    T = _check_rigid(T)
    x, y, z, w = rotation_to_quaternion(T[:3, :3])
    px, py, pz = (float(v) for v in T[:3, 3])
    return Pose(position=Point(x=px, y=py, z=pz), orientation=Quaternion(x=x, y=y, z=z, w=w))


def matrix_to_transform(T: np.ndarray) -> Any:
    """4x4 -> rclpy ``geometry_msgs.msg.Transform``."""
    from geometry_msgs.msg import Quaternion, Transform, Vector3

    T = _check_rigid(T)
    x, y, z, w = rotation_to_quaternion(T[:3, :3])
    tx, ty, tz = (float(v) for v in T[:3, 3])
    return Transform(translation=Vector3(x=tx, y=ty, z=tz), rotation=Quaternion(x=x, y=y, z=z, w=w))


def matrix_to_pose_stamped(T: np.ndarray, stamp: Any, frame_id: str) -> Any:
    """4x4 -> rclpy ``PoseStamped``; ``stamp`` is nanoseconds or a Time message."""
    from geometry_msgs.msg import PoseStamped

    return PoseStamped(header=make_header(stamp, frame_id), pose=matrix_to_pose(T))


def matrix_to_odometry(
    T: np.ndarray, stamp: Any, frame_id: str = "odom", child_frame_id: str = "base_link"
) -> Any:
    """4x4 -> rclpy ``nav_msgs.msg.Odometry`` (pose only; twist and covariances zero)."""
    from nav_msgs.msg import Odometry

    msg = Odometry(header=make_header(stamp, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose = matrix_to_pose(T)
    return msg


def matrix_to_transform_stamped(T: np.ndarray, stamp: Any, frame_id: str, child_frame_id: str) -> Any:
    """4x4 -> rclpy ``TransformStamped`` (for tf2 broadcasting)."""
    from geometry_msgs.msg import TransformStamped

    return TransformStamped(
        header=make_header(stamp, frame_id), child_frame_id=child_frame_id, transform=matrix_to_transform(T)
    )
