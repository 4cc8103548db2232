"""Trajectory accuracy with evo (Grupp 2017): ATE and RPE of an estimated base_link trajectory.

ATE is the RMSE of the translation after SE(3) Umeyama alignment, and also unaligned: Osiris's odom
frame is fixed at the first frame (DESIGN.md), like the simulator's ground truth, so the unaligned
figure is what the map sees. RPE is the translation error per metre travelled.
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


def trajectory_errors(est_stamps_ns: np.ndarray, est_poses: list[np.ndarray],
                      ref_stamps_ns: np.ndarray, ref_poses: list[np.ndarray],
                      max_stamp_diff_s: float = 0.005) -> dict:
    """ATE (aligned, unaligned), RPE per metre and final yaw error of ``est`` against ``ref``."""
    from evo.core import metrics, sync
    from evo.core.units import Unit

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
    rpe_per_m = float("nan")
    if distance > 1.0:
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=1.0, delta_unit=Unit.meters,
                          all_pairs=True)
        rpe.process_data((ref, est))
        rpe_per_m = float(rpe.get_statistic(metrics.StatisticsType.rmse))
    pct = (lambda e: 100.0 * e / distance) if distance > 0 else (lambda e: float("nan"))
    return {
        "matched_frames": int(est.num_poses),
        "distance_m": distance,
        "ate_rmse_m": aligned,
        "ate_rmse_unaligned_m": unaligned,
        "ate_pct_distance": pct(aligned),
        "ate_unaligned_pct_distance": pct(unaligned),
        "rpe_trans_rmse_per_m": rpe_per_m,
        "final_yaw_error_deg": _yaw_error_deg(ref.poses_se3[-1], est.poses_se3[-1]),
    }
