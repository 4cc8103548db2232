"""Keyframe selection after significant motion (paper III-A).

A frame becomes a keyframe when the camera moved more than a translation or rotation
threshold since the last keyframe, or when the number of tracked map points falls below
a fraction of what the first frame after the keyframe tracked (the view changed: the
tracked-points criterion of ORB-SLAM).
The selector only needs poses, so it also serves external odometry sources.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from osiris_ros.settings import setting


@dataclass
class KeyframeConfig:
    min_translation_m: float = setting(0.4, "m; camera travel since the last keyframe that makes one", lo=0)
    min_rotation_deg: float = setting(12.0, "deg; camera rotation since the last keyframe", lo=0, hi=180)
    min_tracked_ratio: float = setting(
        0.5, "tracked now / tracked just after the last keyframe, below it a keyframe", lo=0, hi=1
    )


def relative_motion(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (deg) between two 4x4 poses."""
    R = T_a[:3, :3].T @ T_b[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    return float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), float(angle)


class KeyframeSelector:
    """Decides whether the current pose (and tracking state) makes a new keyframe."""

    def __init__(self, cfg: KeyframeConfig | None = None):
        self.cfg = cfg or KeyframeConfig()
        self.last_pose: np.ndarray | None = None

    def decide(self, T_wc: np.ndarray, tracked_ratio: float | None = None) -> str | None:
        """Return the reason ('first', 'translation', 'rotation', 'tracked_ratio') or None."""
        if self.last_pose is None:
            return "first"
        dt, dr = relative_motion(self.last_pose, T_wc)
        if dt >= self.cfg.min_translation_m:
            return "translation"
        if dr >= self.cfg.min_rotation_deg:
            return "rotation"
        if tracked_ratio is not None and tracked_ratio < self.cfg.min_tracked_ratio:
            return "tracked_ratio"
        return None

    def accept(self, T_wc: np.ndarray) -> None:
        self.last_pose = T_wc.copy()


def body_twist(T_prev: np.ndarray, T_cur: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean linear (m/s) and angular (rad/s) velocity between two poses, in the current body frame."""
    if dt <= 0:
        return np.zeros(3), np.zeros(3)
    D = np.linalg.inv(T_prev) @ T_cur  # motion expressed in the previous body frame
    R = D[:3, :3]
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    rotvec = axis * (angle / (2 * np.sin(angle))) if angle > 1e-9 else 0.5 * axis
    return R.T @ D[:3, 3] / dt, rotvec / dt
