"""Trajectory accuracy: ATE (evo, Grupp 2017) and RPE of an estimated base_link trajectory.

ATE is the RMSE of the translation after SE(3) Umeyama alignment, and also unaligned: Osiris's odom
frame is fixed at the first frame (docs/architecture.md), like the simulator's ground truth, so the unaligned
figure is what the map sees. RPE (Sturm et al., IROS 2012) compares relative motions over pairs of
frames chosen on the reference, never on the estimate (a stalled estimate must not change the
pairs): per frame (consecutive matched frames) and per distance (each frame with the first later
frame at least `rpe_distance_m` further along the reference path; KITTI-style drift in %).
"""

from __future__ import annotations

import copy

import numpy as np


def _trajectory(stamps_ns: np.ndarray, poses: list[np.ndarray]):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[np.asarray(p, float) for p in poses],
                            timestamps=np.asarray(stamps_ns, np.int64) * 1e-9)


def _yaw_error_deg(T_ref: np.ndarray, T_est: np.ndarray) -> float:  # noqa: N803
    d = T_ref[:3, :3].T @ T_est[:3, :3]
    return float(np.degrees(np.arctan2(d[1, 0], d[0, 0])))


def _roll_pitch_deg(R: np.ndarray) -> np.ndarray:  # noqa: N803
    """(N, 2) roll and pitch (deg) of base rotations (N, 3, 3) against the world's z axis."""
    return np.degrees(np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]),
                                np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))], axis=1))


def _relative(T: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(K, 4, 4) motions inv(T_i) T_j."""
    return np.linalg.inv(T[i]) @ T[j]


def relative_pose_errors(
    ref: np.ndarray, est: np.ndarray, i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (deg) error of the motion i -> j, for pose stacks (N, 4, 4)."""
    if len(i) == 0:
        return np.zeros(0), np.zeros(0)
    E = np.linalg.inv(_relative(ref, i, j)) @ _relative(est, i, j)
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    cos = np.clip((np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return trans, np.degrees(np.arccos(cos))


def distance_pairs(ref_xyz: np.ndarray, delta_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j): j is the first frame >= delta_m further along the reference path than i."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(ref_xyz, axis=0), axis=1))]
    j = np.searchsorted(s, s + delta_m, side="left")
    i = np.flatnonzero(j < len(s))
    return i, j[i]


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def trajectory_errors(est_stamps_ns: np.ndarray, est_poses: list[np.ndarray],
                      ref_stamps_ns: np.ndarray, ref_poses: list[np.ndarray],
                      max_stamp_diff_s: float = 0.005, rpe_distance_m: float = 10.0) -> dict:
    """ATE (aligned, unaligned), RPE per frame and per `rpe_distance_m` of ``est`` against ``ref``."""
    from evo.core import metrics, sync

    if len(est_poses) < 2:
        raise ValueError(f"trajectory: need at least 2 estimated poses, got {len(est_poses)}")
    ref, est = sync.associate_trajectories(_trajectory(ref_stamps_ns, ref_poses),
                                           _trajectory(est_stamps_ns, est_poses), max_diff=max_stamp_diff_s)
    distance = float(ref.path_length)

    def ape_rmse(e) -> float:
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, e))
        return float(ape.get_statistic(metrics.StatisticsType.rmse))

    unaligned = ape_rmse(est)
    aligned_traj = copy.deepcopy(est)
    aligned_traj.align(ref, correct_scale=False)
    aligned = ape_rmse(aligned_traj)
    R, E = np.array(ref.poses_se3), np.array(est.poses_se3)
    n = len(R)
    step_t, step_r = relative_pose_errors(R, E, np.arange(n - 1), np.arange(1, n))
    di, dj = distance_pairs(R[:, :3, 3], rpe_distance_m)
    dist_t, dist_r = relative_pose_errors(R, E, di, dj)
    seg = np.linalg.norm(np.diff(R[:, :3, 3], axis=0), axis=1)
    pct = (lambda e: 100.0 * e / distance) if distance > 0 else (lambda e: float("nan"))
    return {
        "matched_frames": int(n),
        "distance_m": distance,
        "max_frame_step_m": float(seg.max()) if len(seg) else 0.0,
        "ate_rmse_m": aligned,
        "ate_rmse_unaligned_m": unaligned,
        "ate_pct_distance": pct(aligned),
        "ate_unaligned_pct_distance": pct(unaligned),
        "rpe_frame_trans_rmse_m": _rmse(step_t),
        "rpe_frame_rot_rmse_deg": _rmse(step_r),
        "rpe_distance_m": float(rpe_distance_m),
        "rpe_distance_pairs": int(len(di)),
        "rpe_distance_trans_rmse_m": _rmse(dist_t),
        "rpe_distance_trans_pct": 100.0 * _rmse(dist_t) / rpe_distance_m,
        "rpe_distance_rot_rmse_deg": _rmse(dist_r),
        "final_yaw_error_deg": _yaw_error_deg(R[-1], E[-1]),
        **_tilt_errors(R, E),
    }


def _tilt_errors(R: np.ndarray, E: np.ndarray) -> dict:  # noqa: N803
    """Roll/pitch and height errors of the (unaligned) estimate: at the end and the largest."""
    rp = _roll_pitch_deg(E[:, :3, :3]) - _roll_pitch_deg(R[:, :3, :3])
    up_r, up_e = R[:, 2, :3], E[:, 2, :3]  # the world's z axis in each base frame
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_r * up_e, axis=1), -1.0, 1.0)))
    dz = E[:, 2, 3] - R[:, 2, 3]
    return {
        "final_roll_error_deg": float(rp[-1, 0]),
        "final_pitch_error_deg": float(rp[-1, 1]),
        "final_z_error_m": float(dz[-1]),
        "max_tilt_error_deg": float(tilt.max()),
        "max_abs_z_error_m": float(np.abs(dz).max()),
    }
