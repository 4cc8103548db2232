"""The ZED 2i's IMU for the simulator: specific force and angular rate along the drive.

The IMU (`zed_imu_link`, axes x forward, y left, z up like `zed_left_camera_frame`, as the ZED ROS 2
wrapper publishes it) moves with the camera. Its pose at the frame times is the frame pose composed
with the camera-IMU extrinsic; between frames the motion is a smooth interpolation of those poses
(cubic spline of the IMU's position, scipy's RotationSpline of its orientation), so what the IMU
measures is exactly consistent with what the camera sees at the frames. At each sample:

  specific force  f = R_wi^T (a_w - g_w)   (accelerometer: gravity included, f = +9.81 m/s^2 up at rest)
  angular rate    w = vee(R_wi^T dR_wi/dt)  (gyroscope, in the IMU frame)

plus a constant bias per bag (drawn from the seed) and white noise of the profile's noise densities
(per-sample standard deviation = density * sqrt(rate)). Defaults are those of a Bosch consumer MEMS
IMU of the ZED 2i's class: accelerometer 150 ug/sqrt(Hz) (BMA280 120, BMI088 175), gyroscope
0.014 deg/s/sqrt(Hz) (BMG160, BMI088); biases are the residual after the ZED's factory calibration
(0.02 m/s^2 and 0.1 deg/s rms per axis; assumed, not a datasheet figure). No bias random walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from osiris_ros.sim.profile import ImuProfile

IMU_FRAME = "zed_imu_link"
CAMERA_FRAME = "zed_left_camera_frame"  # the ZED wrapper's parent of zed_imu_link
STANDARD_GRAVITY = 9.80665
#: zed_left_camera_frame -> zed_imu_link: the IMU sits between the two cameras (ZED 2i), axes aligned
T_CAMERA_IMU = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, -0.06], [0, 0, 1.0, 0], [0, 0, 0, 1]])


@dataclass(frozen=True)
class ImuSamples:
    """`times` (N,) s on the trajectory's clock; `accel` (N, 3) m/s^2 and `gyro` (N, 3) rad/s in the IMU
    frame, noise and bias included; `accel_sigma` / `gyro_sigma`: per-sample noise standard deviations."""

    times: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    accel_sigma: float
    gyro_sigma: float


def simulate_imu(
    times: np.ndarray,
    T_world_imu: np.ndarray,
    gravity_world: np.ndarray,
    cfg: ImuProfile,
    seed: int,
    noise: bool = True,
) -> ImuSamples:
    """IMU samples at `cfg.rate` Hz over [times[0], times[-1]] from the IMU poses (N, 4, 4) at `times`.

    `gravity_world`: the gravity vector in the poses' world (m/s^2, pointing down). ``noise=False``
    gives the exact specific force and rate (tests)."""
    times = np.asarray(times, float)
    if len(times) < 2:
        raise ValueError(f"IMU simulation needs at least 2 poses, got {len(times)}")
    bc = "not-a-knot" if len(times) >= 4 else "natural"  # a run of 2-3 frames too
    pos = CubicSpline(times, T_world_imu[:, :3, 3], axis=0, bc_type=bc)
    rot = RotationSpline(times, Rotation.from_matrix(T_world_imu[:, :3, :3]))
    t = np.arange(times[0], times[-1], 1.0 / cfg.rate)
    R = rot(t).as_matrix()
    acc_w = pos(t, 2)
    f = np.einsum("nji,nj->ni", R, acc_w - np.asarray(gravity_world, float))
    # body rate from the spline's own rotation over +-0.25 ms (central difference, second order)
    h = 2.5e-4
    ta, tb = np.clip(t - h, times[0], times[-1]), np.clip(t + h, times[0], times[-1])
    rel = rot(ta).inv() * rot(tb)
    w = rel.as_rotvec() / (tb - ta)[:, None]
    sa = cfg.accel_noise_density * np.sqrt(cfg.rate)
    sg = cfg.gyro_noise_density * np.sqrt(cfg.rate)
    if noise:
        rng = np.random.default_rng([int(seed), 0x1A0])  # its own stream: the images do not change
        f = f + rng.normal(0.0, cfg.accel_bias, 3) + rng.normal(0.0, sa, f.shape)
        w = w + rng.normal(0.0, cfg.gyro_bias, 3) + rng.normal(0.0, sg, w.shape)
    return ImuSamples(t, f, w, float(sa), float(sg))
