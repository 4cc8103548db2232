#!/usr/bin/env python3
"""Evaluate the stereo VO on a bag against /ground_truth/odom (evo ATE/RPE, keyframes).

Usage: scripts/eval_odometry.py --bag DIR [--keyframe-translation M] [--keyframe-rotation DEG]
       [--ground-truth-frames PARENT:CHILD] [--rpe-distance M] [--set section.field=value ...]
Prints a human summary (ATE aligned/unaligned, RPE per frame and per --rpe-distance metres of the
reference path, frames lost and the longest loss), then the figures as JSON on the last line.
The ground truth must be base_link in odom (header.frame_id / child_frame_id); other frames are an
error unless declared with --ground-truth-frames (then treated as base_link, re-anchored at start).
"""

import argparse
import json
import logging
import sys
import time
from dataclasses import fields, is_dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.odometry.keyframes import KeyframeConfig  # noqa: E402
from osiris_ros.odometry.offline import (  # noqa: E402
    BagTopics,
    evaluate,
    ground_truth,
    imu_rotation_from_tf,
    mount_from_tf,
    run_bag,
)
from osiris_ros.odometry.vo import VOConfig  # noqa: E402
from osiris_ros.odometry.world import MountConfig  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402


def apply_override(cfg: VOConfig, item: str) -> None:
    """Set one nested VOConfig field from "section.field=value" (or "field=value"), typed by the default."""
    key, sep, value = item.partition("=")
    if not sep:
        raise SystemExit(f"--set {item!r}: expected SECTION.FIELD=VALUE")
    *path, name = key.split(".")
    obj = cfg
    for part in path:
        obj = getattr(obj, part, None)
        if obj is None or not is_dataclass(obj):
            raise SystemExit(f"--set {item!r}: no config section {part!r}")
    if name not in {f.name for f in fields(obj)}:
        raise SystemExit(f"--set {item!r}: {type(obj).__name__} has no field {name!r}")
    old = getattr(obj, name)
    setattr(obj, name, (value.lower() in ("1", "true", "yes")) if isinstance(old, bool) else type(old)(value))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", required=True, help="bag directory or file with ZED stereo + /ground_truth/odom")
    ap.add_argument("--ground-truth-topic", default=BagTopics.ground_truth)
    ap.add_argument("--keyframe-translation", type=float, default=KeyframeConfig.min_translation_m)
    ap.add_argument("--keyframe-rotation", type=float, default=KeyframeConfig.min_rotation_deg)
    ap.add_argument("--camera-height", type=float, default=None,
                    help="m (default: the bag's /tf_static base_link -> left camera, "
                    f"else {MountConfig.camera_height})")
    ap.add_argument("--camera-pitch", type=float, default=None,
                    help=f"deg down (default: from /tf_static, else {MountConfig.camera_pitch_deg})")
    ap.add_argument("--estimate-ground", action="store_true", help="camera mount from a ground-plane fit")
    ap.add_argument("--ground-truth-frames", default=None, metavar="PARENT:CHILD",
                    help="accept ground truth in these frames as base_link in odom (explicit conversion)")
    ap.add_argument("--rpe-distance", type=float, default=10.0, help="m of reference path per RPE pair")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="override a VOConfig field, e.g. stereo.min_disparity_px=2 (repeatable)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    cfg = VOConfig(
        keyframes=KeyframeConfig(
            min_translation_m=args.keyframe_translation, min_rotation_deg=args.keyframe_rotation
        ),
    )
    topics = BagTopics(ground_truth=args.ground_truth_topic)
    with BagSource(Path(args.bag)) as bag:
        mount = mount_from_tf(bag, topics) or MountConfig()
        imu_rpy = imu_rotation_from_tf(bag, topics)
    if imu_rpy is not None:  # the camera-IMU rotation from the bag's /tf_static (before --set)
        cfg.imu.rotation_rpy_deg = imu_rpy
    cfg.mount = MountConfig(
        camera_height=mount.camera_height if args.camera_height is None else args.camera_height,
        camera_pitch_deg=mount.camera_pitch_deg if args.camera_pitch is None else args.camera_pitch,
        camera_roll_deg=mount.camera_roll_deg,
        estimate_ground=args.estimate_ground,
    )
    for item in args.set:
        apply_override(cfg, item)
    treat_as = None
    if args.ground_truth_frames:
        parent, _, child = args.ground_truth_frames.partition(":")
        if not parent or not child:
            ap.error(f"--ground-truth-frames {args.ground_truth_frames!r}: expected PARENT:CHILD")
        treat_as = (parent, child)
    with BagSource(Path(args.bag)) as bag:  # frame ids are checked before the (long) VO run
        gt_stamps, gt_poses = ground_truth(bag, topics.ground_truth, treat_as=treat_as)
    t0 = time.perf_counter()
    imu: dict = {}
    results = run_bag(args.bag, cfg, topics, stats=imu)
    wall = time.perf_counter() - t0
    fig = evaluate(results, gt_stamps, gt_poses, rpe_distance_m=args.rpe_distance)
    fig["imu"] = imu
    fig["wall_ms_per_frame"] = 1e3 * wall / max(len(results), 1)
    m = cfg.mount
    print(f"bag: {args.bag}  (camera mount: {m.camera_height:.3f} m, pitch {m.camera_pitch_deg:.2f} deg, "
          f"roll {m.camera_roll_deg:.2f} deg{', ground-plane fit' if m.estimate_ground else ''})")
    print(
        f"frames {fig['frames']} (matched to ground truth {fig['matched_frames']}), "
        f"distance {fig['distance_m']:.2f} m, {fig['wall_ms_per_frame']:.1f} ms/frame incl. decoding"
    )
    print(f"ATE RMSE (SE(3)-aligned) {fig['ate_rmse_m']:.3f} m = {fig['ate_pct_distance']:.2f} % of distance")
    print(
        f"ATE RMSE (unaligned)     {fig['ate_rmse_unaligned_m']:.3f} m = "
        f"{fig['ate_unaligned_pct_distance']:.2f} % of distance"
    )
    print(
        f"RPE per frame            {fig['rpe_frame_trans_rmse_m']:.4f} m, "
        f"{fig['rpe_frame_rot_rmse_deg']:.3f} deg "
        f"(RMSE; largest frame step {fig['max_frame_step_m']:.2f} m)"
    )
    print(
        f"RPE per {fig['rpe_distance_m']:g} m            {fig['rpe_distance_trans_rmse_m']:.4f} m = "
        f"{fig['rpe_distance_trans_pct']:.2f} %, {fig['rpe_distance_rot_rmse_deg']:.3f} deg "
        f"({fig['rpe_distance_pairs']} pairs); final yaw error {fig['final_yaw_error_deg']:.2f} deg"
    )
    print(
        f"end roll/pitch error {fig['final_roll_error_deg']:+.2f} / {fig['final_pitch_error_deg']:+.2f} deg, "
        f"height {fig['final_z_error_m']:+.3f} m (largest tilt {fig['max_tilt_error_deg']:.2f} deg, "
        f"height {fig['max_abs_z_error_m']:.3f} m); IMU: {fig['imu']}"
    )
    print(
        f"frames lost {fig['tracking_losses']}, longest loss {fig['longest_loss_s']:.2f} s "
        f"({fig['longest_loss_frames']} frames); statuses {fig['status_counts']}"
    )
    print(
        f"keyframes {fig['keyframes']}: spacing mean {fig['keyframe_spacing_mean_m']:.2f} m "
        f"(min {fig['keyframe_spacing_min_m']:.2f}, max {fig['keyframe_spacing_max_m']:.2f}), "
        f"reasons {fig['keyframe_reasons']}"
    )
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
