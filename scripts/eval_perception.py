#!/usr/bin/env python3
"""Perception figures of a simulated run against its exact depth and semantics; JSON on the last line.

Keyframes are taken every ``--every-m`` metres along the bag's ``/ground_truth/odom`` (keyframe_node's
translation rule on the true trajectory); the truth at each is rendered from the run's farm model
(``--farm``, default: the ``farm`` folder beside the bag).

Depth (``osiris_ros/eval/depth.py``), per backend, over the pixels whose true depth is within
``--max-range``: median absolute relative error, the share with δ = max(z/z*, z*/z) >= 1.25, coverage,
and the share of plant pixels (true semantics) whose depth is off by more than 0.3 m, and of the plant
pixels 4.5-8 m away (the far planting lines) the share within 0.3 m. ``sgbm_multiview`` is SGBM filled
by the plane sweep over the previous keyframes (``perception/multiview_depth.py``), fed the keyframes
in order at their ground-truth camera poses.

    scripts/eval_perception.py --bag data/demo/bag [--depth sgbm sgbm_multiview onnx] [--every-m 1.0]
        [--limit 30]
        [--onnx-model models/depth_pydnet.onnx] [--onnx-fit none|scale|scale_shift]

Segmentation (``--segmentation [learned vegetation]``, ``osiris_ros/perception/segmentation/
evaluation.py``): per-class IoU on rendered VGA views (``--style-frames``) of farm styles (``--styles``):
``demo`` (the generator's default look) and ``unseen_style`` (``config/farms/unseen_style.yaml`` with
texture shapes outside the training ranges: no training image came from it), and the excess-green +
Otsu baseline on plant vs the rest. ``vegetation`` gets the product's SGBM depth of each pair.

    scripts/eval_perception.py --segmentation [--styles demo unseen_style] [--style-frames 8]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from osiris_ros.eval.depth import evaluate_depth  # noqa: E402
from osiris_ros.odometry.stereo import StereoCamera  # noqa: E402
from osiris_ros.perception.depth_data import (  # noqa: E402
    StereoKeyframe,
    bag_stereo_keyframes,
    render_truth,
    sgbm_multiview_depth,
)
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig  # noqa: E402
from osiris_ros.perception.segmentation import evaluation as segmentation_eval  # noqa: E402
from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig  # noqa: E402
from osiris_ros.semantics import PRODUCE_IDS  # noqa: E402

PLANT_TOLERANCE_M = 0.3
DEPTH_BACKENDS = ("sgbm", "sgbm_multiview", "onnx")
DEFAULT_ONNX = ROOT / "models" / "depth_pydnet.onnx"

DepthFn = Callable[[StereoKeyframe], np.ndarray]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", help="bag directory of a simulated run (make_farm_bag.py OUT/bag): depth figures")
    p.add_argument("--farm", help="farm model directory (default: BAG/../farm)")
    p.add_argument("--every-m", type=float, default=1.0, help="m of travel between keyframes")
    p.add_argument("--limit", type=int, default=None, help="at most this many keyframes")
    p.add_argument("--max-range", type=float, default=10.0, help="m; farther true depth is not scored")
    p.add_argument("--depth", nargs="*", default=["sgbm", "onnx"], choices=DEPTH_BACKENDS,
                   help="depth backends to score")
    p.add_argument("--onnx-model", default=str(DEFAULT_ONNX), help="ONNX depth model (backend onnx)")
    p.add_argument("--onnx-fit", default="", help="fit of the onnx backend (default: the model card's)")
    segmentation_eval.add_arguments(p)
    args = p.parse_args(argv)
    if not args.bag and args.segmentation is None:
        p.error("give --bag (depth figures) and/or --segmentation")
    return args


def load_keyframes(args: argparse.Namespace) -> tuple[StereoCamera, list[StereoKeyframe], list]:
    """The run's camera, its keyframes and the true (depth, labels) at each."""
    farm = Path(args.farm) if args.farm else Path(args.bag).resolve().parent / "farm"
    camera, frames = bag_stereo_keyframes(args.bag, every_m=args.every_m, limit=args.limit)
    keyframes = list(frames)
    if not keyframes:
        raise SystemExit(f"{args.bag}: no keyframes with ground truth (is it a make_farm_bag.py run?)")
    return camera, keyframes, [render_truth(farm, camera, k) for k in keyframes]


def depth_backend(name: str, camera: StereoCamera, args: argparse.Namespace) -> DepthFn:
    if name == "sgbm":
        stereo = StereoDepth(camera.fx, camera.baseline, StereoDepthConfig(), doffs=camera.doffs)
        return lambda k: stereo.depth(k.left, k.right)
    if name == "sgbm_multiview":
        farm = Path(args.farm) if args.farm else Path(args.bag).resolve().parent / "farm"
        stereo = StereoDepth(camera.fx, camera.baseline, StereoDepthConfig(), doffs=camera.doffs)
        return sgbm_multiview_depth(farm, camera, stereo)
    if name == "onnx":
        net = OnnxDepth(camera, OnnxDepthConfig(model=args.onnx_model, fit=args.onnx_fit))
        return lambda k: net.depth(k.left, k.right)
    raise ValueError(f"unknown depth backend {name!r}")


def eval_depth(args: argparse.Namespace, camera: StereoCamera, keyframes: list[StereoKeyframe],
               truths: list) -> dict:
    out = {}
    for name in args.depth:
        out[name] = f = evaluate_depth(depth_backend(name, camera, args), keyframes, truths, PRODUCE_IDS,
                                       args.max_range, PLANT_TOLERANCE_M)
        print(f"depth {name}: median |rel| {f['abs_rel_median'] * 100:.2f} %, "
              f"δ>=1.25 {f['bad_delta'] * 100:.2f} %, coverage {f['coverage'] * 100:.1f} %, "
              f"plant pixels off > {PLANT_TOLERANCE_M} m {f['plant_off'] * 100:.2f} % "
              f"(plant coverage {f['plant_coverage'] * 100:.1f} %), plant pixels 4.5-8 m within "
              f"{PLANT_TOLERANCE_M} m {f['far_plant_within'] * 100:.1f} %, {f['ms_per_keyframe']} ms",
              flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    summary: dict = {}
    if args.bag:
        camera, keyframes, truths = load_keyframes(args)
        summary = {"bag": str(args.bag), "keyframes": len(keyframes), "max_range_m": args.max_range,
                   "resolution": [camera.width, camera.height]}
        if args.depth:
            summary["depth"] = eval_depth(args, camera, keyframes, truths)
    segmentation = segmentation_eval.run(args, ROOT)
    if segmentation is not None:
        summary["segmentation"] = segmentation
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
