"""Robot drive through the farm: up and down rows with U-turns in the headland.

The path follows the chosen lane centrelines (alternating direction) joined by semicircular U-turns
beyond the line ends; it is Gaussian-smoothed (`path_smoothing` m) so curvature (hence yaw rate)
is continuous, gets a slow lateral wander, and a speed profile with the profile's row and turn speeds under an
acceleration limit (smoothed, so velocity and acceleration are continuous). The base_link follows
the ground (height and tilt from the terrain normal) plus small roll/pitch/bounce vibration
(sums of random sinusoids at 1.5-6 Hz, continuous in time). All poses are in the farm frame here;
farm.py re-expresses them in `odom` (the first base_link pose).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from osiris_ros.sim.profile import TrajectoryProfile


@dataclass
class Trajectory:
    """Sampled base_link poses: `times` (N,) seconds from the first frame, `T` (N, 4, 4)."""

    times: np.ndarray
    T: np.ndarray

    def velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,3) linear and (N,3) angular velocity of base_link in base_link (central differences)."""
        t = self.times
        p = self.T[:, :3, 3]
        v_world = np.gradient(p, t, axis=0)
        r = self.T[:, :3, :3]
        dr = np.gradient(r, t, axis=0)
        omega_hat = np.einsum("nji,njk->nik", r, dr)  # R^T dR/dt (skew in body frame)
        w = np.stack([omega_hat[:, 2, 1], omega_hat[:, 0, 2], omega_hat[:, 1, 0]], axis=1)
        v_body = np.einsum("nji,nj->ni", r, v_world)
        return v_body, w


def _smooth_noise(
    rng: np.random.Generator, x: np.ndarray, freqs: tuple[float, float], rms: float, n: int = 6
) -> np.ndarray:
    """Sum of `n` random sinusoids with frequencies in `freqs` (per unit of x), std ~ rms."""
    f = rng.uniform(freqs[0], freqs[1], n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = rng.uniform(0.5, 1.0, n)
    out = (a[None, :] * np.sin(2 * np.pi * f[None, :] * x[:, None] + ph[None, :])).sum(axis=1)
    norm = np.sqrt(0.5 * (a**2).sum())
    return out * (rms / norm)


def plan_path(
    lanes: list[tuple[np.ndarray, float, float]], cfg: TrajectoryProfile, step: float = 0.02
) -> np.ndarray:
    """Dense (M,2) path through `lanes` = [(centreline (K,2) along +x, x_start, x_end), ...].

    Lane k is driven +x for even k and -x for odd k, from `start_before` before the line start of
    the first lane, with U-turns `turn_overshoot` beyond the line ends.
    """
    pts: list[np.ndarray] = []
    for k, (centre, x0, x1) in enumerate(lanes):
        forward = k % 2 == 0
        a = x0 - (cfg.start_before if k == 0 else cfg.turn_overshoot)
        b = x1 + cfg.turn_overshoot
        xs = np.arange(a, b, step) if forward else np.arange(b, a, -step)
        ys = np.interp(xs, centre[:, 0], centre[:, 1])
        pts.append(np.stack([xs, ys], axis=1))
        if k + 1 < len(lanes):
            nxt = lanes[k + 1][0]
            xe = xs[-1]
            y_a = ys[-1]
            y_b = float(np.interp(xe, nxt[:, 0], nxt[:, 1]))
            r = abs(y_b - y_a) / 2.0
            yc = (y_a + y_b) / 2.0
            n_arc = max(int(np.pi * r / step), 8)
            th = np.linspace(0, np.pi, n_arc)[1:-1]
            sgn = 1.0 if forward else -1.0  # bulge direction: beyond the end being driven to
            side = np.sign(y_b - y_a)
            arc = np.stack([xe + sgn * r * np.sin(th), yc - side * r * np.cos(th)], axis=1)
            pts.append(arc)
    return np.concatenate(pts, axis=0)


def build_trajectory(
    path_xy: np.ndarray,
    height_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    grad_fn: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    cfg: TrajectoryProfile,
    fps: float,
    rng: np.random.Generator,
    step: float = 0.02,
) -> Trajectory:
    """Time-parametrise `path_xy` and sample base_link poses at `fps` for the whole drive."""
    xy = gaussian_filter1d(path_xy, sigma=max(cfg.path_smoothing, step) / step, axis=0, mode="nearest")
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    d = np.gradient(xy, s, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.gradient(heading, s)
    # speed: row speed on straights, turn speed where the path turns, accel-limited, smoothed
    v = np.where(np.abs(kappa) > 0.1, cfg.turn_speed, cfg.speed)
    ds = np.diff(s, prepend=0.0)
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * cfg.accel * ds[i]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * cfg.accel * ds[i + 1]))
    v = gaussian_filter1d(v, sigma=1.0 / step, mode="nearest")
    t_of_s = np.concatenate([[0.0], np.cumsum(seg / (0.5 * (v[1:] + v[:-1])))])
    times = np.arange(0.0, t_of_s[-1], 1.0 / fps)
    sk = np.interp(times, t_of_s, s)
    x = np.interp(sk, s, xy[:, 0])
    y = np.interp(sk, s, xy[:, 1])
    psi = np.interp(sk, s, heading)
    wander = _smooth_noise(rng, sk, (1 / 25.0, 1 / 6.0), cfg.lateral_wander)
    x = x - np.sin(psi) * wander
    y = y + np.cos(psi) * wander
    z = height_fn(x, y)
    gx, gy = grad_fn(x, y)
    normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    fwd = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
    fwd -= normal * (fwd * normal).sum(axis=1, keepdims=True)
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    left = np.cross(normal, fwd)
    r_terrain = np.stack([fwd, left, normal], axis=2)
    vib = np.deg2rad(cfg.vibration_deg)
    roll = _smooth_noise(rng, times, (1.5, 6.0), vib)
    pitch = _smooth_noise(rng, times, (1.5, 6.0), vib)
    bounce = _smooth_noise(rng, times, (2.0, 6.0), cfg.vibration_z)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    one, zero = np.ones_like(roll), np.zeros_like(roll)
    rx = np.stack(
        [np.stack([one, zero, zero], 1), np.stack([zero, cr, -sr], 1), np.stack([zero, sr, cr], 1)], 1
    )
    ry = np.stack(
        [np.stack([cp, zero, sp], 1), np.stack([zero, one, zero], 1), np.stack([-sp, zero, cp], 1)], 1
    )
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, :3, :3] = r_terrain @ rx @ ry
    T[:, :3, 3] = np.stack([x, y, z + bounce], axis=1)
    return Trajectory(times, T)
