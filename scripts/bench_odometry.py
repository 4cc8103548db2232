#!/usr/bin/env python3
"""Benchmark the stereo VO per frame at VGA (672x376) and HD720 (1280x720), single-threaded.

The local bundle adjustment's CPU time is printed (per run and per frame; --no-ba-too also runs
without it). Frames come from synthetic demo-farm runs (generated once into --cache, or given with
--vga-bag / --hd720-bag). Prints ms per frame for tracking-only frames and for frames that
create a keyframe, plus the cost of the parts (ORB on one image, stereo matching). A bag with an IMU
is fed to the VO as keyframe_node does (samples up to each frame, inside the timed part; --no-imu:
vision only).
The machine may be shared: figures are CPU time of the (only) thread, which is what one
uncontended core would take; wall-clock time is printed alongside with the load average.
"""

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from osiris_ros.odometry.offline import BagTopics, read_camera, read_imu, stereo_frames  # noqa: E402
from osiris_ros.odometry.vo import StereoVO, VOConfig  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402
from osiris_ros.sim.dataset import make_farm_bag  # noqa: E402

PROFILE = Path(__file__).resolve().parents[1] / "config" / "farms" / "demo.yaml"


def load(bag_path: Path, max_frames: int):
    with BagSource(bag_path) as bag:
        cam = read_camera(bag, BagTopics())
        frames = []
        for f in stereo_frames(bag, BagTopics()):
            frames.append(f)
            if len(frames) >= max_frames:
                break
        imu = read_imu(bag, BagTopics().imu)
    return cam, frames, imu


def bench(name: str, bag_path: Path, max_frames: int, ba: bool = True, use_imu: bool = True) -> None:
    cam, frames, imu = load(bag_path, max_frames)
    cfg = VOConfig()
    cfg.ba.enabled = ba
    cfg.imu.enabled = use_imu
    vo = StereoVO(cam, cfg)
    track_ms, kf_ms, wall_ms = [], [], []
    i = 0
    for f in frames:
        t, w = time.thread_time(), time.perf_counter()
        while use_imu and i < len(imu) and imu[i][0] <= f.stamp_ns:  # the IMU samples up to the frame
            vo.add_imu(*imu[i])
            i += 1
        r = vo.process(f.stamp_ns, f.left, f.right)
        (kf_ms if r.is_keyframe else track_ms).append(1e3 * (time.thread_time() - t))
        wall_ms.append(1e3 * (time.perf_counter() - w))
    orb_ms, stereo_ms = [], []
    for f in frames[:20]:
        t = time.thread_time()
        fl = vo.orb.detect(f.left)
        orb_ms.append(1e3 * (time.thread_time() - t))
        fr = vo.orb.detect(f.right)
        t = time.thread_time()
        vo.stereo.match(fl, fr, f.left, f.right)
        stereo_ms.append(1e3 * (time.thread_time() - t))
    allm = np.array(track_ms + kf_ms)
    imu_text = f"{i} samples, {vo.gravity_keyframes} keyframes with gravity" if use_imu else "off"
    print(
        f"{name} {cam.width}x{cam.height}, {len(frames)} frames ({len(kf_ms)} keyframes), 1 thread, "
        f"IMU {imu_text}, CPU time:"
    )
    print(
        f"  all frames      {allm.mean():6.1f} ms mean, {np.percentile(allm, 95):6.1f} ms p95 "
        f"-> {1e3 / allm.mean():.1f} frames/s"
    )
    if track_ms:
        print(
            f"  tracking only   {np.mean(track_ms):6.1f} ms mean, {np.percentile(track_ms, 95):6.1f} ms p95"
        )
    if kf_ms:
        print(f"  with keyframe   {np.mean(kf_ms):6.1f} ms mean, {np.max(kf_ms):6.1f} ms max")
    print(
        f"  parts: ORB one image {np.mean(orb_ms):.1f} ms, "
        f"stereo matching + sub-pixel {np.mean(stereo_ms):.1f} ms"
    )
    if vo.ba.runs:
        print(
            f"  local BA        {1e3 * vo.ba.cpu_seconds / vo.ba.runs:6.1f} ms per run ({vo.ba.runs} runs), "
            f"{1e3 * vo.ba.cpu_seconds / len(frames):.1f} ms per frame on average"
        )
    elif not ba:
        print("  local BA        off")
    print(f"  wall clock {np.mean(wall_ms):.1f} ms mean (load average {os.getloadavg()[0]:.1f})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vga-bag", type=Path)
    ap.add_argument("--hd720-bag", type=Path)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/osiris_bench_odometry"))
    ap.add_argument("--seconds", type=float, default=4.0, help="length of generated runs")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--resolutions", default="vga,hd720", help="comma-separated: vga, hd720")
    ap.add_argument("--no-ba-too", action="store_true", help="also run without the local BA")
    ap.add_argument("--no-imu", action="store_true", help="ignore the bag's IMU (vision only)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    wanted = {r.strip().lower() for r in args.resolutions.split(",")}
    for name, bag in (("VGA", args.vga_bag), ("HD720", args.hd720_bag)):
        if name.lower() not in wanted:
            continue
        if bag is None:
            run = make_farm_bag(
                PROFILE,
                args.cache / name.lower(),
                compressed=False,
                resolution=name.lower(),
                duration=args.seconds,
                log=lambda *_: None,
            )
            bag = run.bag
        bench(name, bag, args.frames, use_imu=not args.no_imu)
        if args.no_ba_too:
            bench(name, bag, args.frames, ba=False, use_imu=not args.no_imu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
