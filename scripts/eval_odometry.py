#!/usr/bin/env python3
"""Evaluate the stereo VO on a bag against /ground_truth/odom (evo ATE/RPE, keyframes).

Usage: scripts/eval_odometry.py --bag DIR [--keyframe-translation M] [--keyframe-rotation DEG]
Prints a human summary, then the figures as JSON on the last line.
"""

import argparse
import json
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.odometry.keyframes import KeyframeConfig  # noqa: E402
from osiris_ros.odometry.offline import BagTopics, evaluate, ground_truth, run_bag  # noqa: E402
from osiris_ros.odometry.vo import VOConfig  # noqa: E402
from osiris_ros.odometry.world import MountConfig  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", required=True, help="bag directory or file with ZED stereo + /ground_truth/odom")
    ap.add_argument("--ground-truth-topic", default=BagTopics.ground_truth)
    ap.add_argument("--keyframe-translation", type=float, default=KeyframeConfig.min_translation_m)
    ap.add_argument("--keyframe-rotation", type=float, default=KeyframeConfig.min_rotation_deg)
    ap.add_argument("--camera-height", type=float, default=MountConfig.camera_height)
    ap.add_argument("--camera-pitch", type=float, default=MountConfig.camera_pitch_deg)
    ap.add_argument("--estimate-ground", action="store_true", help="camera mount from a ground-plane fit")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    cfg = VOConfig(
        keyframes=KeyframeConfig(
            min_translation_m=args.keyframe_translation, min_rotation_deg=args.keyframe_rotation
        ),
        mount=MountConfig(
            camera_height=args.camera_height,
            camera_pitch_deg=args.camera_pitch,
            estimate_ground=args.estimate_ground,
        ),
    )
    topics = BagTopics(ground_truth=args.ground_truth_topic)
    t0 = time.perf_counter()
    results = run_bag(args.bag, cfg, topics)
    wall = time.perf_counter() - t0
    with BagSource(Path(args.bag)) as bag:
        gt_stamps, gt_poses = ground_truth(bag, topics.ground_truth)
    fig = evaluate(results, gt_stamps, gt_poses)
    fig["wall_ms_per_frame"] = 1e3 * wall / max(len(results), 1)
    print(f"bag: {args.bag}")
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
        f"RPE translation per 1 m  {fig['rpe_trans_rmse_per_m']:.4f} m (RMSE); final yaw error "
        f"{fig['final_yaw_error_deg']:.2f} deg"
    )
    print(f"tracking losses {fig['tracking_losses']}, global re-matches {fig['recoveries']}")
    print(
        f"keyframes {fig['keyframes']}: spacing mean {fig['keyframe_spacing_mean_m']:.2f} m "
        f"(min {fig['keyframe_spacing_min_m']:.2f}, max {fig['keyframe_spacing_max_m']:.2f}), "
        f"reasons {fig['keyframe_reasons']}"
    )
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
