#!/usr/bin/env python3
"""Milliseconds per keyframe of every perception backend, on VGA keyframes of a bag; JSON last line.

Each backend runs over ``--keyframes`` stereo keyframes of ``--bag`` (default the demo run, ZED 2i VGA
672x376) after one warm-up call; the figures are the median wall time and the mean CPU time per
keyframe (this process only). ``--threads`` caps OpenCV's and onnxruntime's threads (1 = a core of a
2-core robot computer; 0 = library default). Figures taken on a loaded machine are upper bounds.

    scripts/bench_perception.py [--bag data/demo/bag] [--keyframes 10] [--threads 1]
        [--grounding-model G.onnx --sam-encoder E.onnx --sam-decoder D.onnx]

Backends: ``depth/sgbm`` (matching, checks, confidence) with either left-right check (``mirrored``,
the default: a second matching pass, or ``ordering``), ``depth/sgbm+multiview`` (SGBM filled by the
plane sweep against the two previous keyframes at their ground-truth poses, ``perception/
multiview_depth.py``; a simulated run's bag with its ``farm`` beside it), ``depth/onnx`` with our
model without and with the per-keyframe scale or scale/shift fit (sparse stereo matches);
``segmentation/learned`` and ``segmentation/vegetation`` on the left image (vegetation's SGBM depth
computed beforehand, not timed).
``segmentation/grounded`` only with your Grounding DINO + SAM exports (``--grounding-model
--sam-encoder --sam-decoder``): none ship, and none can be fetched here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from osiris_ros.odometry.stereo import StereoCamera  # noqa: E402
from osiris_ros.perception.depth_data import StereoKeyframe, bag_stereo_keyframes, sgbm_multiview_depth  # noqa: E402
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig  # noqa: E402
from osiris_ros.perception.segmentation.evaluation import segmentation_benchmarks  # noqa: E402
from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig  # noqa: E402

Backend = Callable[[StereoKeyframe], object]
GROUNDED_FLAGS = ("grounding_model", "sam_encoder", "sam_decoder")


def depth_backends(camera: StereoCamera, threads: int, onnx_model: str, bag: str = "") -> dict[str, Backend]:
    backends: dict[str, Backend] = {}
    for check in ("mirrored", "ordering"):
        config = StereoDepthConfig(lr_check=check)
        stereo = StereoDepth(camera.fx, camera.baseline, config, doffs=camera.doffs)
        name = "depth/sgbm" if check == "mirrored" else f"depth/sgbm lr_check={check}"
        backends[name] = lambda k, stereo=stereo: stereo.compute(k.left, k.right)
        if check == "mirrored" and (sweep := multiview_backend(camera, stereo, bag)) is not None:
            backends["depth/sgbm+multiview"] = sweep
    if Path(onnx_model).is_file():
        config = OnnxDepthConfig(model=onnx_model, threads=max(threads, 1))
        for fit in ("none", "scale", "scale_shift"):
            net = OnnxDepth(camera, replace(config, fit=fit))
            backends[f"depth/onnx fit={fit}"] = lambda k, net=net: net.depth(k.left, k.right)
    else:
        print(f"{onnx_model}: no such model, onnx not timed")
    return backends


def multiview_backend(camera: StereoCamera, stereo: StereoDepth, bag: str) -> Backend | None:
    """SGBM + the sweep, fed the keyframes in order at their true camera poses (needs BAG/../farm)."""
    farm = Path(bag).resolve().parent / "farm"
    if not farm.is_dir():
        print(f"{farm}: no farm model beside the bag, depth/sgbm+multiview not timed")
        return None
    return sgbm_multiview_depth(farm, camera, stereo)


def segmentation_backends(
    camera: StereoCamera, keyframes: list[StereoKeyframe], threads: int,
    grounded_models: dict[str, str] | None = None,
) -> dict[str, Backend]:
    """learned and vegetation on the left image; vegetation's SGBM depth is computed beforehand."""
    stereo = StereoDepth(camera.fx, camera.baseline, doffs=camera.doffs)
    depth = {id(k): stereo.compute(k.left, k.right).depth for k in keyframes}
    fns = segmentation_benchmarks(camera, max(threads, 1), grounded_models)
    return {name: (lambda k, fn=fn: fn(k.left, depth[id(k)])) for name, fn in fns.items()}


def time_backend(fn: Backend, keyframes: list[StereoKeyframe]) -> dict:
    fn(keyframes[0])  # warm-up (lazy allocations, first-run costs)
    wall, cpu = [], []
    for k in keyframes:
        w, c = time.perf_counter(), time.process_time()
        fn(k)
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return {"ms_median": round(1000 * float(np.median(wall)), 1), "ms_max": round(1000 * max(wall), 1),
            "cpu_ms_mean": round(1000 * float(np.mean(cpu)), 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", default=str(ROOT / "data" / "demo" / "bag"))
    ap.add_argument("--keyframes", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="threads per library (0 = library default)")
    ap.add_argument("--onnx-model", default=str(ROOT / "models" / "depth_pydnet.onnx"))
    for flag in GROUNDED_FLAGS:
        ap.add_argument(f"--{flag.replace('_', '-')}", help="grounded backend: your ONNX export "
                        "(all three to time it; signatures in perception/segmentation/grounded.py)")
    a = ap.parse_args(argv)
    grounded = {flag: getattr(a, flag) for flag in GROUNDED_FLAGS}
    if any(grounded.values()) and not all(grounded.values()):
        raise SystemExit(f"grounded: give all of {['--' + f.replace('_', '-') for f in GROUNDED_FLAGS]}")
    if a.threads:
        cv2.setNumThreads(a.threads)
    camera, frames = bag_stereo_keyframes(a.bag, every_m=1.0, stride=8, limit=a.keyframes)
    keyframes = list(frames)
    if not keyframes:
        raise SystemExit(f"{a.bag}: no stereo keyframes")
    out = {"bag": a.bag, "resolution": [camera.width, camera.height], "keyframes": len(keyframes),
           "threads": a.threads, "backends": {}}
    backends = {**depth_backends(camera, a.threads, a.onnx_model, a.bag),
                **segmentation_backends(camera, keyframes, a.threads,
                                        grounded if all(grounded.values()) else None)}
    for name, fn in backends.items():
        out["backends"][name] = r = time_backend(fn, keyframes)
        print(f"{name}: {r['ms_median']} ms median per keyframe (max {r['ms_max']}), "
              f"{r['cpu_ms_mean']} CPU ms", flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
