"""Gravity direction per keyframe from the IMU: the roll/pitch reference of the VO (local_ba.py).

Stereo VO observes rotation only relative to its first frame, so roll and pitch drift (on the vineyard
profile 2.3 and 1.6 deg over 36 m); the accelerometer of the ZED 2i measures the specific force
f = R_wi^T (a_w - g_w), whose mean over a window is the gravity direction once the robot's own
acceleration is accounted for. This is the gravity alignment of visual-inertial initialisation
(VINS-Mono, Qin et al. 2018, section V; ORB-SLAM3's inertial initialisation, Campos et al. 2021)
reduced to its rotational part and kept as an absolute prior on every keyframe, as a gravity-
direction (roll/pitch) factor of visual-inertial estimators (OKVIS, Leutenegger et al. 2015, makes
roll/pitch observable from the same accelerometer term).

Per keyframe at t_k, from the IMU samples of the window [t_k - window_s, t_k] (causal: nothing
after the keyframe is needed):
  * each sample's specific force is rotated into the IMU frame at t_k by integrating the gyro
    backwards from t_k (the window is short: a 0.1 deg/s gyro bias rotates it by < 0.1 deg), so
    vibration and turning do not blur the direction;
  * the samples are averaged with a hat kernel B on three VO frame times t0 < t1 < t2 = t_k; for any
    motion, the hat-weighted mean of the acceleration is the second divided difference of the
    positions, D = 2 [(p2 - p1)/(t2 - t1) - (p1 - p0)/(t1 - t0)] / (t2 - t0), so
    R_wk m = D - g with m = sum B R_k,s f_s dt: the robot's own acceleration (starting, braking,
    turning, bounce) is removed with the VO's positions, and up in the IMU frame is m - R_wk^T D;
  * its standard deviation: the accelerometer white noise through the kernel
    (density * sqrt(integral B^2)) and `acceleration_sigma`, what is left of the robot's acceleration
    (VO position noise over the window, the IMU's lever arm), both over g.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from osiris_ros.settings import setting

from .world import R_BASE_OPTICAL

STANDARD_GRAVITY = 9.80665


@dataclass
class ImuConfig:
    enabled: bool = setting(True, "use the IMU's gravity as a roll/pitch prior when IMU samples come")
    rotation_rpy_deg: tuple[float, ...] = setting(
        (0.0, 0.0, 0.0),
        "deg; roll, pitch, yaw of the IMU frame in the left camera frame (x forward, y left, z up: "
        "zed_left_camera_frame); ZED 2i: 0 0 0 (zed_imu_link is aligned with it to a fraction of a degree)",
    )
    window_s: float = setting(
        1.0, "s of IMU samples before a keyframe in its gravity direction", lo=0.1, hi=5
    )
    accel_noise_density: float = setting(
        1.5e-3, "m/s^2/sqrt(Hz); accelerometer white noise (ZED 2i class MEMS: ~150 ug/sqrt(Hz))", lo=0
    )
    acceleration_sigma: float = setting(
        0.05, "m/s^2; the robot's acceleration left after removing the VO's (its position noise over "
        "the window): with the noise, sets the prior's weight", lo=0, lo_open=True,
    )
    huber_sigmas: float = setting(
        2.0, "Huber threshold of the gravity prior, in its sigmas", lo=0, lo_open=True
    )
    max_gap_s: float = setting(0.05, "s; a larger gap between IMU samples leaves the keyframe without prior",
                               lo=0, lo_open=True)
    max_force_error: float = setting(
        1.0, "m/s^2; a window whose gravity magnitude is this far from 9.81 is not used (bumps, bad IMU)",
        lo=0, lo_open=True,
    )
    init_keyframes: int = setting(3, "keyframes whose gravity, averaged, fixes it in the VO world", lo=1)


def camera_R_imu(rpy_deg) -> np.ndarray:  # noqa: N802
    """Rotation of the IMU frame into the left optical frame from its roll, pitch, yaw (deg) in the
    camera frame (x forward, y left, z up)."""
    rpy = tuple(float(a) for a in rpy_deg)
    if len(rpy) != 3 or not np.all(np.isfinite(rpy)):
        raise ValueError(f"imu.rotation_rpy_deg = {list(rpy)}: expected three finite angles (deg)")
    R_cam_imu = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
    return R_BASE_OPTICAL.T @ R_cam_imu


@dataclass(frozen=True)
class GravityMeasurement:
    up_cam: np.ndarray  # (3,) unit up (against gravity) in the left optical frame at the keyframe
    sigma_rad: float  # its standard deviation (per axis, small angle)
    force: float  # m/s^2, the gravity magnitude measured (9.81 when all is well)


class GravityEstimator:
    """Buffers IMU samples (stamp, specific force, angular rate) and measures gravity at keyframes."""

    def __init__(self, cfg: ImuConfig | None = None):
        self.cfg = cfg or ImuConfig()
        self.R_ci = camera_R_imu(self.cfg.rotation_rpy_deg)
        self.samples: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self.rejected = 0  # windows refused by max_force_error

    def __len__(self) -> int:
        return len(self.samples)

    def newest_ns(self) -> int | None:
        return self.samples[-1][0] if self.samples else None

    def add(self, stamp_ns: int, accel: np.ndarray, gyro: np.ndarray) -> None:
        """One IMU sample in the IMU frame (m/s^2, gravity included; rad/s). A stamp not after the
        previous one raises ValueError (the sample is not kept)."""
        accel, gyro = np.asarray(accel, float).reshape(3), np.asarray(gyro, float).reshape(3)
        if not (np.all(np.isfinite(accel)) and np.all(np.isfinite(gyro))):
            raise ValueError(f"IMU sample at {stamp_ns} ns is not finite")
        if self.samples and stamp_ns <= self.samples[-1][0]:
            raise ValueError(
                f"IMU sample at {stamp_ns} ns is not after the previous one ({self.samples[-1][0]} ns)")
        self.samples.append((int(stamp_ns), accel, gyro))
        keep_ns = int(3 * self.cfg.window_s * 1e9)
        while self.samples[-1][0] - self.samples[0][0] > keep_ns:
            self.samples.popleft()

    def measure(self, frames: list[tuple[int, np.ndarray]], T_wc: np.ndarray) -> GravityMeasurement | None:
        """Up in the camera frame at the last of `frames` (stamp ns, camera pose in the VO world, in time
        order; `T_wc` is that last pose), or None without a full window of samples and frames."""
        c = self.cfg
        t2 = frames[-1][0]
        w_ns = int(c.window_s * 1e9)
        stamps = np.array([f[0] for f in frames], np.int64)
        i0 = int(np.searchsorted(stamps, t2 - w_ns, side="right")) - 1  # latest frame at or before t2 - w
        if i0 < 0 or stamps[i0] < t2 - 2 * w_ns:
            return None
        if len(stamps) - i0 < 3:
            return None
        middle = stamps[i0 + 1 : -1]  # the frame nearest to the window's middle
        i1 = i0 + 1 + int(np.argmin(np.abs(middle - (stamps[i0] + t2) // 2)))
        t0, t1 = stamps[i0], stamps[i1]
        gap_ns = c.max_gap_s * 1e9
        if not self.samples or self.samples[0][0] > t0 + gap_ns or self.samples[-1][0] < t2 - gap_ns:
            return None
        ts = np.array([s[0] for s in self.samples], np.int64)
        sel = (ts >= t0) & (ts <= t2)
        if sel.sum() < 4:
            return None
        t = (ts[sel] - t2) * 1e-9  # s, <= 0
        if np.diff(np.r_[(t0 - t2) * 1e-9, t, 0.0]).max() > c.max_gap_s:
            return None
        acc = np.array([s[1] for s, k in zip(self.samples, sel, strict=True) if k])
        gyr = np.array([s[2] for s, k in zip(self.samples, sel, strict=True) if k])
        # rotations R_k,s of each sample's IMU frame into the IMU frame at t2, integrating backwards
        dt = np.diff(np.r_[t, 0.0])
        steps = Rotation.from_rotvec(-gyr * dt[:, None]).as_matrix()
        R = np.empty((len(t), 3, 3))
        cur = np.eye(3)
        for j in range(len(t) - 1, -1, -1):
            cur = cur @ steps[j]
            R[j] = cur
        # hat kernel on (t0, t1, t2), unit integral; trapezoid weights of the samples
        a, b = (t0 - t2) * 1e-9, (t1 - t2) * 1e-9
        hat = np.where(t <= b, (t - a) / (b - a), -t / (-b)) * (2.0 / -a)
        hat = np.clip(hat, 0.0, None)
        dts = np.gradient(t) if len(t) > 1 else np.ones(1)
        wts = hat * dts
        norm = wts.sum()
        if norm <= 0:
            return None
        m = np.einsum("n,nij,nj->i", wts, R, acc) / norm
        # the kernel-weighted acceleration of the IMU from the VO's positions (second divided difference;
        # the IMU's few-cm lever arm is left out: over a 1 s window it changes D by ~1 mm/s^2)
        R_ci = self.R_ci
        T_ci = np.eye(4)
        T_ci[:3, :3] = R_ci
        p = [(frames[i][1] @ T_ci)[:3, 3] for i in (i0, i1)] + [(T_wc @ T_ci)[:3, 3]]
        ta, tb, tc = t0 * 1e-9, t1 * 1e-9, t2 * 1e-9
        D = 2.0 * ((p[2] - p[1]) / (tc - tb) - (p[1] - p[0]) / (tb - ta)) / (tc - ta)
        R_wi = T_wc[:3, :3] @ R_ci
        up_imu = m - R_wi.T @ D
        force = float(np.linalg.norm(up_imu))
        if abs(force - STANDARD_GRAVITY) > c.max_force_error:
            self.rejected += 1
            return None
        noise = c.accel_noise_density * np.sqrt(float(np.sum(hat**2 * dts))) / norm  # white noise, weighted
        sigma = float(np.hypot(noise, c.acceleration_sigma) / STANDARD_GRAVITY)
        return GravityMeasurement(R_ci @ up_imu / force, sigma, force)
