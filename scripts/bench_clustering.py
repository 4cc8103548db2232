#!/usr/bin/env python3
"""Benchmark of plant-object clustering + merging (paper III-C) per keyframe.

A synthetic farm (``--lines`` planting lines of ``--plants`` bush surfaces each, sampled on a
``--voxel`` grid as TSDF mesh vertices would be, plus the soil between them) is swept by a camera
window of ``--view`` metres advancing ``--step`` metres per keyframe; each keyframe's vertices go
through ``ObjectSegmenter.process``. Prints ms per keyframe (mean, p95, max) and, as JSON on the last
line, those figures with the vertex counts and the number of objects found.

    .venv/bin/python scripts/bench_clustering.py [--lines 3 --plants 40 --tolerance 0.22]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from osiris_ros.objects.clustering import ClusteringConfig, ObjectSegmenter  # noqa: E402
from osiris_ros.perception.ground_truth import voxel_downsample  # noqa: E402


def synthetic_farm(lines: int, plants: int, spacing: float, lane: float, voxel: float, seed: int):
    """Voxelised vertices (points, labels, ids) of bush ellipsoid surfaces on lines, and soil."""
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    for li in range(lines):
        for pi in range(plants):
            c = np.array([pi * spacing + rng.uniform(-0.1, 0.1), li * lane, 0.6])
            n = 6000
            d = rng.normal(size=(n, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            parts.append(c + d * [0.35, 0.3, 0.55])
            labels.append(np.where(rng.random(n) < 0.05, 4, 3))
    gx, gy = np.meshgrid(np.arange(-1, plants * spacing + 1, voxel), np.arange(-1, lines * lane, voxel))
    soil = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    parts.append(soil)
    labels.append(np.ones(len(soil), dtype=int))
    return voxel_downsample(np.concatenate(parts), np.concatenate(labels), voxel)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lines", type=int, default=3)
    ap.add_argument("--plants", type=int, default=40, help="plants per line")
    ap.add_argument("--spacing", type=float, default=1.2, help="m between plants along a line")
    ap.add_argument("--lane", type=float, default=3.0, help="m between lines")
    ap.add_argument("--voxel", type=float, default=0.05, help="m, vertex grid")
    ap.add_argument("--view", type=float, default=6.0, help="m of the line seen per keyframe")
    ap.add_argument("--step", type=float, default=1.0, help="m the view advances per keyframe")
    ap.add_argument("--tolerance", type=float, default=0.22, help="cluster tolerance, m")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    pts, lab, ids = synthetic_farm(a.lines, a.plants, a.spacing, a.lane, a.voxel, a.seed)
    seg = ObjectSegmenter(ClusteringConfig(cluster_tolerance=a.tolerance))
    times, sizes = [], []
    for x0 in np.arange(-1.0, a.plants * a.spacing, a.step):
        sel = (pts[:, 0] >= x0) & (pts[:, 0] < x0 + a.view)
        t0 = time.perf_counter()
        seg.process(pts[sel], lab[sel], ids[sel], stamp_ns=int((x0 + 1) * 1e9))
        times.append((time.perf_counter() - t0) * 1e3)
        sizes.append(int(sel.sum()))
    t = np.array(times)
    out = {
        "keyframes": len(t),
        "vertices_per_keyframe": int(np.mean(sizes)),
        "produce_vertices_per_keyframe": int(np.mean(sizes) * np.isin(lab, [3, 4]).mean()),
        "ms_mean": round(float(t.mean()), 2),
        "ms_p95": round(float(np.percentile(t, 95)), 2),
        "ms_max": round(float(t.max()), 2),
        "objects": len(seg.objects),
        "objects_expected": a.lines * a.plants,
        "cluster_tolerance": a.tolerance,
    }
    print(f"clustering+merging: {out['ms_mean']} ms/keyframe mean, p95 {out['ms_p95']}, max {out['ms_max']} "
          f"({out['vertices_per_keyframe']} vertices/keyframe); {out['objects']} objects "
          f"(expected {out['objects_expected']})")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
