"""Offline VO over a recorded stereo bag and trajectory evaluation with evo.

`stereo_frames` reads a ZED-layout bag (rosbags via BagSource, msg_adapters for
decoding), pairs left/right images by header stamp and yields grey stereo pairs;
`run_bag` runs StereoVO over them (with the bag's IMU, when it has one, fed in stamp order up to each
frame, as keyframe_node does); `evaluate` compares the estimated base_link
trajectory with /ground_truth/odom (ATE, RPE: ``osiris_ros.eval.trajectory``, evo) and adds
the tracking and keyframe statistics.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters.camera_info import camera_info_to_model
from msg_adapters.compressed import compressed_to_numpy
from msg_adapters.images import image_to_numpy
from msg_adapters.imu import imu_to_numpy
from msg_adapters.poses import odometry_to_matrix, transform_stamped_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros.eval.trajectory import trajectory_errors
from osiris_ros.playback.bag_source import BagSource
from osiris_ros.sync import StampJoiner

from .features import to_gray
from .stereo import StereoCamera
from .vo import StereoVO, VOConfig, VOResult
from .world import R_BASE_OPTICAL, MountConfig

log = logging.getLogger(__name__)

ZED = "/zed/zed_node"


@dataclass(frozen=True)
class BagTopics:
    left: str = f"{ZED}/left/image_rect_color"
    right: str = f"{ZED}/right/image_rect_color"
    left_info: str = f"{ZED}/left/camera_info"
    right_info: str = f"{ZED}/right/camera_info"
    ground_truth: str = "/ground_truth/odom"
    imu: str = f"{ZED}/imu/data"


@dataclass
class StereoFrame:
    stamp_ns: int
    left: np.ndarray  # grey uint8
    right: np.ndarray


def read_camera(bag: BagSource, topics: BagTopics) -> StereoCamera:
    """Stereo model from the first CameraInfo of each camera in the bag."""
    models = {}
    for m in bag.messages([topics.left_info, topics.right_info]):
        models.setdefault(m.topic, camera_info_to_model(bag.deserialize(m.cdr, m.msgtype)))
        if len(models) == 2:
            left, right = models[topics.left_info], models[topics.right_info]
            return StereoCamera.from_projections(left.P, right.P, left.width, left.height)
    raise ValueError(f"{bag.path}: needs CameraInfo on {topics.left_info} and {topics.right_info}")


def mount_from_tf(bag: BagSource, topics: BagTopics, base_frame: str = "base_link") -> MountConfig | None:
    """Camera mount (height, pitch, roll) from the bag's /tf_static chain base_link -> left camera.

    The left camera frame is the left CameraInfo's header.frame_id. None when the bag has no such
    chain. Only height, pitch and roll enter the VO's world frame (docs/architecture.md); a lateral or forward
    offset or a yaw of the camera is reported and ignored.
    """
    cam_frame = None
    for m in bag.messages([topics.left_info]):
        cam_frame = str(bag.deserialize(m.cdr, m.msgtype).header.frame_id).lstrip("/")
        break
    T = _static_chain(bag, cam_frame, base_frame)
    if T is None:
        return None
    M = T[:3, :3] @ R_BASE_OPTICAL.T  # = rot_y(pitch) @ rot_x(roll) for a camera without yaw
    pitch = float(np.degrees(np.arctan2(-M[2, 0], M[0, 0])))
    roll = float(np.degrees(np.arctan2(-M[1, 2], M[1, 1])))
    yaw = float(np.degrees(np.arctan2(M[1, 0], M[0, 0])))
    if abs(yaw) > 1.0 or np.linalg.norm(T[:2, 3]) > 0.05:
        log.warning("camera %s has yaw %.1f deg / offset %s m in %s: ignored (only height, pitch, roll)",
                    cam_frame, yaw, np.round(T[:2, 3], 3), base_frame)
    return MountConfig(camera_height=float(T[2, 3]), camera_pitch_deg=pitch, camera_roll_deg=roll)


def _static_chain(bag: BagSource, frame: str | None, base_frame: str) -> np.ndarray | None:
    """Pose of `frame` in `base_frame` from the bag's /tf_static (None without that chain)."""
    if frame is None or "/tf_static" not in {t.topic for t in bag.topics()}:
        return None
    parent_of: dict[str, tuple[str, np.ndarray]] = {}
    for m in bag.messages(["/tf_static"]):
        for tf in bag.deserialize(m.cdr, m.msgtype).transforms:
            child = str(tf.child_frame_id).lstrip("/")
            parent_of[child] = (str(tf.header.frame_id).lstrip("/"), transform_stamped_to_matrix(tf))
    T, hops = np.eye(4), 0
    while frame != base_frame:
        if frame not in parent_of or hops > len(parent_of):
            return None
        parent, T_pc = parent_of[frame]
        T, frame, hops = T_pc @ T, parent, hops + 1
    return T


def imu_rotation_from_tf(bag: BagSource, topics: BagTopics, base_frame: str = "base_link") -> tuple | None:
    """The IMU's roll, pitch, yaw (deg) in the left camera frame (x forward, y left, z up), as
    ``imu.rotation_rpy_deg``, from the bag's /tf_static (the IMU frame is its first Imu message's
    frame_id); None when the bag has no IMU or no such chain."""
    if topics.imu not in {t.topic for t in bag.topics()}:
        return None
    imu_frame = cam_frame = None
    for m in bag.messages([topics.imu]):
        imu_frame = str(bag.deserialize(m.cdr, m.msgtype).header.frame_id).lstrip("/")
        break
    for m in bag.messages([topics.left_info]):
        cam_frame = str(bag.deserialize(m.cdr, m.msgtype).header.frame_id).lstrip("/")
        break
    T_bi, T_bc = _static_chain(bag, imu_frame, base_frame), _static_chain(bag, cam_frame, base_frame)
    if T_bi is None or T_bc is None:
        return None
    R_cam_imu = R_BASE_OPTICAL @ T_bc[:3, :3].T @ T_bi[:3, :3]  # optical -> x forward, y left, z up
    return tuple(float(a) for a in Rotation.from_matrix(R_cam_imu).as_euler("xyz", degrees=True))


def stereo_frames(bag: BagSource, topics: BagTopics, tolerance_ns: int = 5_000_000,
                  gray: bool = True) -> Iterator[StereoFrame]:
    """Stamp-paired grey (or, ``gray=False``, as decoded) stereo frames; uses <topic>/compressed when
    the raw topic is absent."""
    present = {t.topic for t in bag.topics()}
    names = []
    for t in (topics.left, topics.right):
        if t in present:
            names.append(t)
        elif t + "/compressed" in present:
            names.append(t + "/compressed")
        else:
            raise ValueError(f"{bag.path}: no image topic {t} (or {t}/compressed); topics: {sorted(present)}")
    pairer = StampJoiner(("left", "right"), tolerance_ns=tolerance_ns, max_pending=30)
    for m in bag.messages(names):
        msg = bag.deserialize(m.cdr, m.msgtype)
        side = ("left", "right")[names.index(m.topic)]
        img = compressed_to_numpy(msg, m.topic) if m.topic.endswith("/compressed") else image_to_numpy(msg)
        pairer.add(side, stamp_to_ns(msg.header.stamp), img, now_ns=0)
        for pair in pairer.pop(now_ns=0).released:
            left, right = pair.items["left"], pair.items["right"]
            yield StereoFrame(pair.stamp_ns, *((to_gray(left), to_gray(right)) if gray else (left, right)))


def ground_truth(
    bag: BagSource,
    topic: str,
    frames: tuple[str, str] = ("odom", "base_link"),
    treat_as: tuple[str, str] | None = None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Stamps (ns) and 4x4 poses of the ground-truth odometry topic, checked to be `frames`.

    The estimate is base_link in odom (`frames` = (header.frame_id, child_frame_id) expected).
    Ground truth in other frames is an error, unless `treat_as` names them explicitly: their child
    is then taken as base_link and their world re-anchored at the first pose (odom's definition).
    """
    stamps, poses, seen = [], [], None
    for m in bag.messages([topic]):
        msg = bag.deserialize(m.cdr, m.msgtype)
        ids = (str(msg.header.frame_id).lstrip("/"), str(msg.child_frame_id).lstrip("/"))
        if seen is None:
            seen = ids
            if ids != tuple(frames) and (treat_as is None or ids != tuple(treat_as)):
                raise ValueError(
                    f"{bag.path}: ground truth {topic} is {ids[1]!r} in {ids[0]!r}, but the estimate is "
                    f"{frames[1]!r} in {frames[0]!r}; convert it, or declare it explicitly "
                    f"(eval_odometry.py --ground-truth-frames {ids[0]}:{ids[1]}) to treat {ids[1]!r} as "
                    f"{frames[1]!r} with its world re-anchored at the first pose"
                )
        elif ids != seen:
            raise ValueError(f"{bag.path}: ground truth {topic} changes frames from {seen} to {ids}")
        stamps.append(stamp_to_ns(msg.header.stamp))
        poses.append(odometry_to_matrix(msg))
    if not stamps:
        raise ValueError(f"{bag.path}: no ground truth on {topic}")
    if seen != tuple(frames):
        anchor = np.linalg.inv(poses[0])
        poses = [anchor @ T for T in poses]
    return np.array(stamps, np.int64), poses


def read_imu(bag: BagSource, topic: str) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Every IMU sample of the bag's `topic` in stamp order ([] without the topic)."""
    if topic not in {t.topic for t in bag.topics()}:
        return []
    samples = [imu_to_numpy(bag.deserialize(m.cdr, m.msgtype), topic) for m in bag.messages([topic])]
    return sorted(samples, key=lambda s: s[0])


def run_bag(path: str | Path, cfg: VOConfig | None = None, topics: BagTopics | None = None,
            stats: dict | None = None) -> list[VOResult]:
    """Run StereoVO over every stereo frame of the bag, with its IMU samples up to each frame;
    `stats` (a dict) gets the IMU figures: samples, keyframes with gravity, gravity fixed or not."""
    topics = topics or BagTopics()
    with BagSource(Path(path)) as bag:
        vo = StereoVO(read_camera(bag, topics), cfg)
        imu = read_imu(bag, topics.imu) if vo.cfg.imu.enabled else []
        results, i = [], 0
        for f in stereo_frames(bag, topics):
            while i < len(imu) and imu[i][0] <= f.stamp_ns:
                vo.add_imu(*imu[i])
                i += 1
            results.append(vo.process(f.stamp_ns, f.left, f.right))
        if stats is not None:
            stats.update(imu_samples=len(imu), gravity_keyframes=vo.gravity_keyframes,
                         gravity_fixed=vo.up_world is not None, gravity_rejected=vo.gravity.rejected)
        return results


def longest_run(flags: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of True in a boolean array ((0, 0) when none)."""
    flags = np.asarray(flags, bool)
    if not flags.any():
        return 0, 0
    edges = np.flatnonzero(np.diff(np.r_[0, flags.astype(np.int8), 0]))
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return int(starts[k]), int(ends[k] - starts[k])


def evaluate(
    results: list[VOResult],
    gt_stamps_ns: np.ndarray,
    gt_poses: list[np.ndarray],
    rpe_distance_m: float = 10.0,
) -> dict:
    """ATE / RPE (``osiris_ros.eval.trajectory``), tracking and keyframe figures of a VO run.

    A frame is lost when its pose is dead reckoning (status "lost"); the longest loss is the time
    from the last tracked frame before the longest run of lost frames to the first one after it.
    """
    stamps = np.array([r.stamp_ns for r in results], np.int64)
    figures = trajectory_errors(
        stamps, [r.pose_base for r in results], gt_stamps_ns, gt_poses, rpe_distance_m=rpe_distance_m
    )
    kf = [r for r in results if r.is_keyframe]
    kf_pos = np.array([r.pose_base[:3, 3] for r in kf]) if kf else np.zeros((0, 3))
    spacing = np.linalg.norm(np.diff(kf_pos, axis=0), axis=1) if len(kf_pos) > 1 else np.zeros(0)
    statuses = [r.status for r in results]
    lost = np.array([s == "lost" for s in statuses], bool)
    start, length = longest_run(lost)
    longest_s = 0.0
    if length:
        a, b = max(start - 1, 0), min(start + length, len(stamps) - 1)
        longest_s = (stamps[b] - stamps[a]) * 1e-9
    return {
        "frames": len(results),
        **figures,
        "tracking_losses": int(lost.sum()),
        "longest_loss_frames": length,
        "longest_loss_s": float(longest_s),
        "status_counts": {k: statuses.count(k) for k in sorted(set(statuses))},
        "recoveries": statuses.count("recovered"),
        "keyframes": len(kf),
        "keyframe_spacing_mean_m": float(spacing.mean()) if len(spacing) else float("nan"),
        "keyframe_spacing_min_m": float(spacing.min()) if len(spacing) else float("nan"),
        "keyframe_spacing_max_m": float(spacing.max()) if len(spacing) else float("nan"),
        "keyframe_reasons": {
            k: sum(r.keyframe_reason == k for r in kf) for k in sorted({r.keyframe_reason for r in kf})
        },
    }
