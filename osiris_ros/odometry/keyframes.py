"""Keyframe selection after significant motion (paper III-A), and the mapping's views between them.

A frame becomes a keyframe when the camera moved more than a translation or rotation
threshold since the last keyframe, or when the number of tracked map points falls below
a fraction of what the first frame after the keyframe tracked (the view changed: the
tracked-points criterion of ORB-SLAM).
The selector only needs poses, so it also serves external odometry sources.

A *view* (:class:`ViewSelector`) is a frame between keyframes that keyframe_node also publishes as a
keyframe bundle, for the mapping only (the VO's map does not take it): the far planting lines are seen
through the gaps of the near one, which move with the camera, so the fused map needs depth from more
places than the VO needs keyframes. Demo bag, SGBM depth at the true poses, scored on the plants seen
from keyframes every 0.4 m: depth every 0.4 / 0.3 / 0.25 / 0.2 m covers 82 / 87 / 89 / 92 % of the
visible plants with plant-labelled mesh, and finds 80 / 84 / 84 / 91 % of them.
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


@dataclass
class ViewConfig:
    min_translation_m: float = setting(
        0.2, "m; camera travel since the last keyframe or view that makes a frame a view for the mapping "
        "(0 = keyframes only)", lo=0)
    min_rotation_deg: float = setting(6.0, "deg; camera rotation since the last keyframe or view",
                                      lo=0, hi=180)
    wait_for_pipeline: bool = setting(
        True, "live: a view goes out only once the pipeline finished the last keyframe or view "
        "(topics.pipeline_done, when something publishes it), so views use idle CPU and never queue up")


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


class ViewSelector:
    """Decides whether a frame that is not a keyframe goes out as a view (:class:`ViewConfig`)."""

    def __init__(self, cfg: ViewConfig | None = None):
        self.cfg = cfg or ViewConfig()
        self.last_pose: np.ndarray | None = None  # of the last keyframe or view published
        self.last_stamp: int | None = None
        self.done_stamp: int | None = None  # the newest keyframe or view the pipeline finished

    def published(self, stamp_ns: int, T_wc: np.ndarray) -> None:
        """A keyframe or view went out at ``stamp_ns`` with camera pose ``T_wc``."""
        self.last_pose, self.last_stamp = T_wc.copy(), int(stamp_ns)

    def finished(self, stamp_ns: int) -> None:
        """The pipeline finished the keyframe or view of ``stamp_ns``."""
        self.done_stamp = int(stamp_ns) if self.done_stamp is None else max(self.done_stamp, int(stamp_ns))

    def due(self, T_wc: np.ndarray) -> bool:
        """Whether a frame of camera pose ``T_wc`` (no keyframe) is far enough from the last one out."""
        c = self.cfg
        if c.min_translation_m <= 0 or self.last_pose is None:
            return False
        dt, dr = relative_motion(self.last_pose, T_wc)
        return dt >= c.min_translation_m or (c.min_rotation_deg > 0 and dr >= c.min_rotation_deg)

    def ready(self, pipeline_waits: bool) -> bool:
        """Whether a view may go out now: always, unless ``pipeline_waits`` (live, with a pipeline end to
        hear from) and ``wait_for_pipeline``, then once the pipeline finished the last one out."""
        if not (pipeline_waits and self.cfg.wait_for_pipeline):
            return True
        done, last = self.done_stamp, self.last_stamp
        return done is not None and last is not None and done >= last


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
