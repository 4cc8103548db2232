"""Camera mount and world frame (docs/architecture.md, "Frames").

World `odom`: z up, origin on the ground below the camera at the first frame.
`base_link`: on the ground below the camera, x forward, y left, z up. The left optical
frame (x right, y down, z forward) is `camera_height` above base_link, pitched down by
`camera_pitch_deg` (and rolled by `camera_roll_deg` about the forward axis).
The mount can optionally be estimated from the first stereo cloud by a RANSAC ground
plane fit (Fischler & Bolles 1981).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from osiris_ros.settings import setting

# Columns: optical x (right), y (down), z (forward) expressed in base_link (x fwd, y left, z up).
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass
class MountConfig:
    camera_height: float = setting(0.7, "m; left camera above the ground", lo=0, lo_open=True, hi=10)
    camera_pitch_deg: float = setting(10.0, "deg; positive = looking down", lo=-90, hi=90)
    camera_roll_deg: float = setting(0.0, "deg about the forward axis", lo=-90, hi=90)
    estimate_ground: bool = setting(False, "replace height/pitch/roll by a ground-plane fit at start")
    ground_ransac_threshold: float = setting(0.03, "m; ground-plane inlier distance", lo=0, lo_open=True)
    ground_max_tilt_deg: float = setting(30.0, "deg; plane normal within this of the nominal up", lo=0, hi=90)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def base_T_camera(height: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """4x4 pose of the left optical frame in base_link."""
    T = np.eye(4)
    T[:3, :3] = rot_y(np.radians(pitch_deg)) @ rot_x(np.radians(roll_deg)) @ R_BASE_OPTICAL
    T[2, 3] = height
    return T


def mount_from_ground_plane(normal_cam: np.ndarray, offset: float) -> tuple[float, float, float]:
    """(height, pitch_deg, roll_deg) from the ground plane n.p + offset = 0 in the optical frame.

    `normal_cam` is the unit up-normal (pointing from the ground towards the camera).
    """
    n = np.asarray(normal_cam, float) / np.linalg.norm(normal_cam)
    # Up expressed in the optical frame is (-sin(roll)cos(pitch), -cos(roll)cos(pitch), -sin(pitch)).
    pitch = np.degrees(np.arcsin(np.clip(-n[2], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(-n[0], -n[1]))
    return float(offset), float(pitch), float(roll)


def fit_ground_plane(
    points_cam: np.ndarray, cfg: MountConfig, rng: np.random.Generator | None = None, iterations: int = 200
) -> tuple[np.ndarray, float] | None:
    """RANSAC plane through optical-frame points, constrained near the nominal ground.

    Returns (unit up-normal, offset) with n.p + offset = 0 for ground points, or None.
    """
    if len(points_cam) < 20:
        return None
    rng = rng or np.random.default_rng(0)
    up_nominal = base_T_camera(cfg.camera_height, cfg.camera_pitch_deg, cfg.camera_roll_deg)[:3, :3].T[:, 2]
    cos_tilt = np.cos(np.radians(cfg.ground_max_tilt_deg))
    samples = rng.integers(0, len(points_cam), size=(iterations, 3))
    a, b, c = points_cam[samples[:, 0]], points_cam[samples[:, 1]], points_cam[samples[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n *= np.sign(n @ up_nominal)[:, None]
    ok &= n @ up_nominal >= cos_tilt
    if not ok.any():
        return None
    n, a = n[ok], a[ok]
    d = -np.einsum("ij,ij->i", n, a)
    dist = np.abs(points_cam @ n.T + d)  # (N, hypotheses)
    best = int(np.argmax((dist < cfg.ground_ransac_threshold).sum(axis=0)))
    inl = points_cam[dist[:, best] < cfg.ground_ransac_threshold]
    if len(inl) < 10:
        return None
    centroid = inl.mean(axis=0)
    normal = np.linalg.svd(inl - centroid)[2][2]
    normal *= np.sign(normal @ up_nominal)
    return normal, float(-normal @ centroid)
