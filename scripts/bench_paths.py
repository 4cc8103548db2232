#!/usr/bin/env python3
"""Per-keyframe time of layer 2 (ESDF, GVD, sparse path graph) at a given voxel size.

Drives a robot-centred active window (``--radius`` m half-size, ``--height`` m of voxels) along a
lane of a synthetic block of bush rows (``osiris_ros/sim/occupancy.py``: 6 planting lines 3 m apart,
30 m long, a headland and a hedge), one keyframe every 0.5 m, the camera's field of view marking
what is observed, and times ``PlacesPipeline.update`` (``osiris_ros/mapping/places.py``: what the
mapping stage runs per keyframe). ``--repeats`` runs the drive several times; the figures are the
median and the 90th percentile over all keyframes, in milliseconds of wall time and of process CPU
time (``*_cpu``: what a step costs when other processes wait for the same cores; wall times on a
loaded machine are upper bounds). The last line is JSON.

    .venv/bin/python scripts/bench_paths.py [--voxel-size 0.1] [--radius 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from osiris_ros.mapping.places import PlacesPipeline  # noqa: E402
from osiris_ros.sim.occupancy import RowBlock, make_world, observe, window  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--voxel-size", type=float, default=0.1, help="m")
    ap.add_argument("--radius", type=float, default=8.0, help="m, half-size of the active window")
    ap.add_argument("--height", type=float, default=4.5, help="m of voxels in the window's z")
    ap.add_argument("--keyframes", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()

    block = RowBlock(lines=6, line_length=30.0, voxel_size=a.voxel_size, z_range=(-1.5, a.height - 1.5))
    world = make_world(block)
    names = ("esdf", "gvd", "sparsify", "total", "esdf_cpu", "gvd_cpu", "sparsify_cpu", "total_cpu")
    times: dict[str, list[float]] = {k: [] for k in names}
    nodes = 0
    shape = None
    for _ in range(a.repeats):
        seen = np.zeros(world.occupied.shape[:2], dtype=bool)
        places = PlacesPipeline()
        for k in range(a.keyframes):
            xy = (-3.0 + 0.5 * k, 2.5 * block.lane_spacing)
            observe(world, seen, xy, 0.0)
            win = window(world, xy, a.radius, seen)
            shape = win.shape
            places.update(win)
            t = places.timings
            values = (t.esdf_ms, t.gvd_ms, t.sparsify_ms, t.total_ms, t.esdf_cpu_ms, t.gvd_cpu_ms,
                      t.sparsify_cpu_ms, t.cpu_ms)
            for name, v in zip(times, values, strict=True):
                times[name].append(v)
        nodes = len(places.graph)
    summary = {
        "voxel_size": a.voxel_size,
        "window": list(shape),
        "keyframes": a.keyframes * a.repeats,
        "places": nodes,
        "median_ms": {k: round(float(np.median(v)), 1) for k, v in times.items()},
        "p90_ms": {k: round(float(np.percentile(v, 90)), 1) for k, v in times.items()},
    }
    print(f"window {shape[0]} x {shape[1]} x {shape[2]} voxels of {a.voxel_size} m, "
          f"{summary['keyframes']} keyframes, {nodes} places at the end")
    for k in times:
        print(f"  {k:9s} median {summary['median_ms'][k]:6.1f} ms   p90 {summary['p90_ms'][k]:6.1f} ms")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
