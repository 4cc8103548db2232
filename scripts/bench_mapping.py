#!/usr/bin/env python3
"""Speed and memory of the mapping stage (layers 1-2: the ``Mapper`` that mapping_node runs).

Per keyframe: TSDF integration, meshing, ESDF, GVD, sparsification (and the path-node mesh
links) in milliseconds, and the process's resident memory as the run goes on (it must stay flat
on a long run: blocks beyond the active radius leave the TSDF, their mesh and vertex ids go to disk);
the growth over the second half is a least-squares slope in MB per minute of the drive.

Inputs are the simulator's exact depth and semantics rendered at keyframes (every 0.4 m or 12
degrees of the drive, keyframe_node's thresholds), so rendering is not timed:

    scripts/bench_mapping.py                                   # the demo run (data/demo)
    scripts/bench_mapping.py --profile config/farms/long.yaml --keyframes 300   # long: a slice
    scripts/bench_mapping.py --run DIR --depth sgbm            # SGBM depth of a run's bag

``--profile`` generates the profile's farm model and drive (no bag) into ``data/tsdf-<name>/`` on
first use, with a VGA camera like the demo. OpenBLAS runs one thread, as in mapping_node. Wall and
this process's CPU time per keyframe (CPU is what ranks code on a shared machine). The last line
printed is the JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

# OpenBLAS single-threaded unless the environment says otherwise, as in mapping_node (osiris_ros/nodes/
# __init__.py), before numpy loads: the bench times what the node runs (with two threads the TSDF's
# (N, 3) @ (3, 3) voxel projection took ~5x the CPU of one thread on this 2-core VM)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from osiris_ros.eval.mapping import DEPTH_SOURCES, keyframes, select_keyframes  # noqa: E402
from osiris_ros.mapping.mapper import Mapper, MapperConfig  # noqa: E402
from osiris_ros.mapping.tsdf import TsdfConfig  # noqa: E402
from osiris_ros.perception.sim_truth import SimulatorTruth  # noqa: E402

STAGES = ("tsdf_integration", "meshing", "esdf", "gvd", "sparsification", "place_mesh_links")


def rss_mb() -> float:
    """Current resident set size of this process [MB]."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def profile_farm(profile: Path) -> Path:
    """The farm model + drive of ``profile`` (generated once into data/tsdf-<name>/farm)."""
    from osiris_ros.sim.camera import StereoCamera
    from osiris_ros.sim.farm import generate_farm, save_farm
    from osiris_ros.sim.profile import load_profile

    prof = load_profile(profile)
    out = ROOT / "data" / f"tsdf-{prof.name}" / "farm"
    if not (out / "trajectory.npz").is_file():
        print(f"generating the farm model of {profile} into {out} ...", flush=True)
        farm, trajectory = generate_farm(prof, camera=StereoCamera.zed2i("vga"))
        save_farm(farm, out, trajectory)
    return out


def farm_keyframes(farm_dir: Path, truth: SimulatorTruth, limit: int | None):
    """(stamp, T_odom_cam, depth, labels) of the exact renders along the farm's drive."""
    from osiris_ros.sim.farm import load_trajectory

    traj = load_trajectory(farm_dir)
    stamps = (np.asarray(traj.times) * 1e9).astype(np.int64)
    for stamp, T in select_keyframes(stamps, list(traj.T), truth.farm.T_base_camera, 0.4, 12.0)[:limit]:  # noqa: N806
        depth, labels = truth.render(T, truth.farm.camera)
        yield stamp, T, depth, labels


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, default=ROOT / "data" / "demo", help="farm run directory")
    p.add_argument("--profile", type=Path, help="farm profile: bench its drive instead of --run")
    p.add_argument("--depth", choices=DEPTH_SOURCES, default="ground_truth", help="with --run")
    p.add_argument("--keyframes", type=int, help="first N keyframes only")
    p.add_argument("--voxel-size", type=float, default=TsdfConfig.voxel_size)
    p.add_argument("--no-paths", action="store_true", help="layer 1 only")
    args = p.parse_args()

    if args.profile:
        farm_dir = profile_farm(args.profile)
        truth = SimulatorTruth(farm_dir)
        source = farm_keyframes(farm_dir, truth, args.keyframes)
        name = args.profile.stem
    else:
        truth = SimulatorTruth(args.run / "farm")
        source = ((k.stamp_ns, k.T_odom_cam, k.depth, k.labels)
                  for k in keyframes(args.run, truth, args.depth, limit=args.keyframes))
        name = str(args.run)
    camera = truth.farm.camera
    mapper = Mapper(MapperConfig(tsdf=TsdfConfig(voxel_size=args.voxel_size), build_paths=not args.no_paths))
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    totals, cpu, rss, blocks, travelled, stamps = [], [], [], [], [], []
    last = None
    dist = 0.0
    rss0 = rss_mb()
    for stamp, T, depth, labels in source:  # noqa: N806
        t0, c0 = time.perf_counter(), time.process_time()
        update = mapper.process(depth, labels, camera.K, T, stamp)
        totals.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
        for s in STAGES:
            times[s].append(update.timings_ms.get(s, 0.0))
        if last is not None:
            dist += float(np.linalg.norm(T[:3, 3] - last))
        last = T[:3, 3]
        rss.append(rss_mb())
        blocks.append(len(mapper.tsdf))
        travelled.append(dist)
        stamps.append(stamp)
    n = len(totals)
    if not n:
        raise SystemExit("no keyframes")

    def stats(v: list[float]) -> dict:
        a = np.asarray(v)
        return {"mean": round(float(a.mean()), 1), "median": round(float(np.median(a)), 1),
                "p95": round(float(np.percentile(a, 95)), 1)}

    quarters = [min(n - 1, int(q * n)) for q in (0.25, 0.5, 0.75, 1.0)]
    drive_s = (np.asarray(stamps) - stamps[0]) / 1e9
    half = drive_s >= drive_s[-1] / 2
    slope = float(np.polyfit(drive_s[half], np.asarray(rss)[half], 1)[0]) * 60 if half.sum() >= 4 else None
    summary = {
        "run": name, "keyframes": n, "distance_m": round(dist, 1), "voxel_size": args.voxel_size,
        "ms_per_keyframe": {s: stats(v) for s, v in times.items()},
        "ms_per_keyframe_layers_1_2": stats(totals),
        "cpu_ms_per_keyframe_layers_1_2": stats(cpu),  # this process's CPU: what ranks code on a shared VM
        "rss_mb": {"start": round(rss0, 1),
                   "peak": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                   "at_25_50_75_100_pct": [round(rss[i], 1) for i in quarters],
                   "second_half_mb_per_drive_min": None if slope is None else round(slope, 2)},
        "active_blocks_at_25_50_75_100_pct": [blocks[i] for i in quarters],
        "archived_triangles": len(mapper.archive),
        "active_mesh_vertices": len(mapper.mesh),
        "load_average": [round(x, 2) for x in os.getloadavg()],  # timings on a loaded machine say little
    }
    l12, c12, mem = (summary[k] for k in ("ms_per_keyframe_layers_1_2", "cpu_ms_per_keyframe_layers_1_2",
                                           "rss_mb"))
    print(f"{name}: {n} keyframes over {dist:.0f} m; layers 1-2 {l12['median']} ms/keyframe median, "
          f"{l12['mean']} mean, {l12['p95']} p95 (CPU {c12['median']} / {c12['mean']} / {c12['p95']}); "
          f"RSS {mem['at_25_50_75_100_pct']} MB at 25/50/75/100 %, "
          f"{mem['second_half_mb_per_drive_min']} MB per minute of drive over the second half; "
          f"load average {summary['load_average']}")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
