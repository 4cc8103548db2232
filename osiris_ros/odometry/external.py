"""Ego-motion from an existing odometry stream (e.g. the ZED's /zed/zed_node/odom).

Poses of base_link are buffered by stamp and looked up at an image stamp by linear
interpolation of the translation and spherical interpolation of the rotation between
the bracketing poses (or the nearest pose within a tolerance). The stream is re-anchored
so that odom starts at the first used pose, like the VO world frame, and keyframes are
selected from the camera motion by the same KeyframeSelector.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .keyframes import KeyframeConfig, KeyframeSelector
from .tracking import invert
from .vo import VOResult
from .world import MountConfig, base_T_camera


class PoseBuffer:
    """Time-ordered 4x4 poses with interpolated lookup."""

    def __init__(self, tolerance_ns: int, maxlen: int = 400):
        self.tolerance_ns = int(tolerance_ns)
        self.stamps: deque[int] = deque(maxlen=maxlen)
        self.poses: deque[np.ndarray] = deque(maxlen=maxlen)

    def add(self, stamp_ns: int, T: np.ndarray) -> None:
        if self.stamps and stamp_ns <= self.stamps[-1]:
            return  # out of order or repeated: keep the buffer monotonic
        self.stamps.append(int(stamp_ns))
        self.poses.append(np.asarray(T, float))

    def newest(self) -> int | None:
        return self.stamps[-1] if self.stamps else None

    def lookup(self, stamp_ns: int) -> np.ndarray | None:
        """Interpolated pose at stamp_ns, the nearest one within tolerance, or None."""
        if not self.stamps:
            return None
        i = bisect_left(self.stamps, stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == stamp_ns:
            return self.poses[i].copy()
        if 0 < i < len(self.stamps):
            s0, s1 = self.stamps[i - 1], self.stamps[i]
            if s1 - s0 <= 2 * self.tolerance_ns:
                a = (stamp_ns - s0) / (s1 - s0)
                T0, T1 = self.poses[i - 1], self.poses[i]
                T = np.eye(4)
                rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
                T[:3, :3] = Slerp([0.0, 1.0], rots)([a]).as_matrix()[0]
                T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
                return T
        near = min(
            (j for j in (i - 1, i) if 0 <= j < len(self.stamps)), key=lambda j: abs(self.stamps[j] - stamp_ns)
        )
        if abs(self.stamps[near] - stamp_ns) <= self.tolerance_ns:
            return self.poses[near].copy()
        return None


class ExternalOdometry:
    """Turns external base_link poses into VOResults with keyframe selection."""

    def __init__(self, mount: MountConfig | None = None, keyframes: KeyframeConfig | None = None):
        m = mount or MountConfig()
        self.T_base_cam = base_T_camera(m.camera_height, m.camera_pitch_deg, m.camera_roll_deg)
        self.selector = KeyframeSelector(keyframes)
        self.T_anchor: np.ndarray | None = None

    def process(self, stamp_ns: int, T_src_base: np.ndarray) -> VOResult:
        if self.T_anchor is None:
            self.T_anchor = invert(T_src_base)
        pose_base = self.T_anchor @ T_src_base
        pose_cam = pose_base @ self.T_base_cam
        reason = self.selector.decide(pose_cam)
        if reason is not None:
            self.selector.accept(pose_cam)
        return VOResult(stamp_ns, pose_base, pose_cam, reason is not None, 0, 0, "external", reason)
