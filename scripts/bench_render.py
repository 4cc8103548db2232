#!/usr/bin/env python3
"""Benchmark the farm simulator: farm generation time, stereo render frames/s (VGA, HD720), demo bag size.

Prints wall-clock frames/s (what a bag generation sees on this machine, including other load) and
CPU seconds per stereo frame (independent of other processes). The demo bag size is read from a
complete run in --demo-run (generate one with scripts/make_farm_bag.py, or pass --make-demo).
Example: scripts/bench_render.py --frames 10 --demo-run data/demo
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig
from osiris_ros.sim.camera import StereoCamera
from osiris_ros.sim.dataset import make_farm_bag
from osiris_ros.sim.farm import generate_farm
from osiris_ros.sim.profile import load_profile
from osiris_ros.sim.renderer import StereoRenderer

ROOT = Path(__file__).resolve().parents[1]


def image_quality(renderer: StereoRenderer, poses: list) -> None:
    """ORB features on JPEG-decoded left images and SGBM depth vs ground truth (valid pixels < 10 m)."""
    cam = renderer.camera
    orb = cv2.ORB_create(nfeatures=2000)
    stereo = StereoDepth(cam.fx, cam.baseline, StereoDepthConfig(max_depth=10.0))
    for T in poses:
        f = renderer.render(T)
        jpg = cv2.imdecode(
            cv2.imencode(".jpg", f.left, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], cv2.IMREAD_GRAYSCALE
        )
        kps = orb.detect(jpg, None)
        pts = np.array([k.pt for k in kps]).reshape(-1, 2)
        cells = np.zeros((4, 4), int)
        np.add.at(
            cells, ((pts[:, 1] * 4 / cam.height).astype(int), (pts[:, 0] * 4 / cam.width).astype(int)), 1
        )
        depth = stereo.depth(f.left, f.right)
        valid = np.isfinite(depth) & np.isfinite(f.depth) & (f.depth < 10.0)
        valid[:, :64] = False
        rel = np.abs(depth[valid] - f.depth[valid]) / f.depth[valid]
        print(
            f"  ORB {len(kps)} features, {(cells >= 5).sum()}/16 grid cells with >= 5; "
            f"SGBM median rel. depth error {np.median(rel) * 100:.2f}% on {valid.mean() * 100:.0f}% of pixels"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default=str(ROOT / "config/farms/demo.yaml"))
    ap.add_argument("--frames", type=int, default=10, help="stereo frames rendered per resolution")
    ap.add_argument("--demo-run", default=str(ROOT / "data" / "demo"), help="run directory of the demo bag")
    ap.add_argument("--make-demo", action="store_true", help="generate the demo run if it is missing")
    ap.add_argument("--long", action="store_true", help="also time the long (14 x 250 m) farm model")
    a = ap.parse_args()

    profile = load_profile(a.profile)
    t0 = time.perf_counter()
    farm, traj = generate_farm(profile)
    print(
        f"farm '{profile.name}': {len(farm.faces)} faces, {len(farm.ground_truth['plants'])} plants, "
        f"generated in {time.perf_counter() - t0:.1f} s"
    )
    step = max(len(traj.times) // a.frames, 1)
    for res in ("vga", "hd720"):
        cam = StereoCamera.zed2i(res)
        r = StereoRenderer(farm, cam)
        poses = [traj.T[k] @ farm.T_base_camera for k in range(0, step * a.frames, step)]
        r.render(poses[0])  # warm-up
        w, c = time.perf_counter(), time.process_time()
        for T in poses:
            r.render(T)
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        print(
            f"render {res} {cam.width}x{cam.height}: {len(poses) / wall:.1f} stereo frames/s wall, "
            f"{cpu / len(poses):.3f} CPU s/frame ({len(poses)} frames)"
        )
        if res == "vga":
            image_quality(r, poses[:: max(len(poses) // 3, 1)])
    run = Path(a.demo_run)
    if a.make_demo:
        make_farm_bag(a.profile, run, compressed=True)
    manifest = run / "manifest.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        args = m["args"]
        print(
            f"demo bag ({run}): {m['frames']} stereo frames, {m['bag_bytes'] / 1e6:.1f} MB "
            f"({args['storage']}, compressed={args['compressed']}), took {m['total_seconds']:.0f} s"
        )
    else:
        print(f"demo bag: no complete run in {run} (pass --make-demo)")
    if a.long:
        lp = load_profile(ROOT / "config/farms/long.yaml")
        t0 = time.perf_counter()
        lf, _ = generate_farm(lp)
        print(
            f"farm 'long': {len(lf.faces)} faces, {len(lf.ground_truth['plants'])} plants, "
            f"{len(lf.ground_truth['rows'])} rows, generated in {time.perf_counter() - t0:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
