#!/usr/bin/env python3
"""Layer 2 on a simulated run with a perfect layer 1: ESDF, GVD and path graph from the exact surface.

For a farm run directory (``scripts/make_farm_bag.py`` output: ``farm/`` with its trajectory,
``ground_truth.json``), without DDS: keyframes every ``--keyframe-distance`` m along the true
trajectory; at each, the simulator's exact depth and semantics are back-projected into labelled
occupancy (``mapping/oracle_occupancy.py``), the robot-centred window (``--radius``) goes through
``compute_esdf`` -> ``extract_gvd`` -> ``PathGraph.update`` (what the mapping stage runs on its TSDF),
and the final path graph is scored against the ground truth (``osiris_ros/eval/paths.py``): node
clearance, nodes inside lanes, edges crossing planting lines, coverage of each driven row lane by one
connected chain. Per-keyframe wall and CPU times of the three steps are printed too (wall times on a
loaded 2-core machine are upper bounds). The last line is a JSON summary.

    .venv/bin/python scripts/eval_paths.py data/demo [--voxel-size 0.1] [--radius 8] [--plot out.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from osiris_ros.eval.paths import path_metrics  # noqa: E402
from osiris_ros.mapping.gvd import GvdConfig  # noqa: E402
from osiris_ros.mapping.oracle_occupancy import run_on_truth  # noqa: E402
from osiris_ros.mapping.path_graph import PathGraph, PathGraphConfig  # noqa: E402
from osiris_ros.mapping.places import PlacesConfig  # noqa: E402


def plot(path: Path, graph: PathGraph, truth: dict, traj_xy: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 12))
    for ln in truth.get("lines", []):
        q = np.asarray(ln["points"])
        ax.plot(q[:, 0], q[:, 1], "g-", lw=3, alpha=0.5)
    for lane in truth.get("lanes", []):
        q = np.asarray(lane["centerline"])
        ax.plot(q[:, 0], q[:, 1], ":", color="0.6", lw=0.8)
    pos = {n.id: n.position for n in graph.nodes()}
    for a, b in graph.edges:
        ax.plot([pos[a][0], pos[b][0]], [pos[a][1], pos[b][1]], "b-", lw=1)
    xy = np.array(list(pos.values())).reshape(-1, 3)
    ax.plot(xy[:, 0], xy[:, 1], "ro", ms=3)
    ax.plot(traj_xy[:, 0], traj_xy[:, 1], "c--", lw=0.8)
    ax.set_aspect("equal")
    fig.savefig(path, dpi=90)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="farm run directory (farm/, ground_truth.json)")
    ap.add_argument("--voxel-size", type=float, default=0.1, help="m")
    ap.add_argument("--radius", type=float, default=8.0, help="m, half-size of the active window")
    ap.add_argument("--keyframe-distance", type=float, default=0.5, help="m between keyframes")
    ap.add_argument("--min-clearance", type=float, default=GvdConfig.min_clearance, help="m")
    ap.add_argument("--duration", type=float, help="s of the drive to map (default: the whole planned drive "
                    "of the farm, farm/trajectory.npz; the bag may hold only its start)")
    ap.add_argument("--plot", type=Path, help="PNG of the path graph over the ground truth")
    a = ap.parse_args()

    truth = json.loads((a.run / "ground_truth.json").read_text())
    config = PlacesConfig(paths=PathGraphConfig(gvd=GvdConfig(min_clearance=a.min_clearance)))
    run = run_on_truth(a.run / "farm", a.duration, a.keyframe_distance, a.voxel_size, a.radius, config)
    graph = run.places.graph
    positions = {n.id: np.asarray(n.position) for n in graph.nodes()}
    clearance = {n.id: n.clearance for n in graph.nodes()}
    m = path_metrics(positions, clearance, graph.edges, truth, a.min_clearance, run.trajectory_xy)
    times = run.times
    if a.plot:
        plot(a.plot, graph, truth, run.trajectory_xy)
    summary = {
        "keyframes": run.keyframes,
        "voxel_size": a.voxel_size,
        "window": [int(s) for s in run.window_shape],
        "metrics": m.as_dict(),
        "removed_over_run": run.removed,
        "ids_created": graph.ids_created,
        "ms_mean": {k: round(float(np.mean(v)), 1) for k, v in times.items()},
        "ms_max": {k: round(float(np.max(v)), 1) for k, v in times.items()},
    }
    print(f"path nodes {m.nodes}, edges {m.edges}; clearance >= {a.min_clearance} m: {m.clearance_ok:.1%}; "
          f"in lanes: {m.in_lanes:.1%}; edges crossing lines: {m.crossing_edges}")
    for lane in m.lanes:
        print(f"  lane {lane.id} ({lane.kind}): driven {lane.driven[1] - lane.driven[0]:.1f} m, "
              f"one chain covers {lane.coverage:.1%} (components {lane.components}, "
              f"longest uncovered {lane.max_gap:.2f} m)")
    print("ms per keyframe, wall (CPU) mean / max: " + ", ".join(
        f"{k} {summary['ms_mean'][k]} ({summary['ms_mean'][k + '_cpu']}) / {summary['ms_max'][k]}"
        for k in ("esdf", "gvd", "sparsify")))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
