#!/usr/bin/env python3
"""The main job: build the demo farm's scene graph with the Osiris launcher, score it, show it.

1. Generates the demo run on first use (synthetic ZED 2i bag + ground truth + farm model, in
   ``data/demo``; about a minute), then reuses it.
2. Runs the launcher (``scripts/launch.py``; ``osiris_ros/launching.py``) on its bag: one process per
   node over DDS, the bag in lock-step (``--rate R`` plays it like a live camera instead), with the
   product's own perception by default (``--depth sgbm``; ``--exact`` takes depth and semantics from the
   simulator's truth instead, to see what perfect inputs give).
3. Scores the graph and the odometry against the ground truth and writes what a person looks at.

Leaves in OUT (default ``out/``): ``scene_graph.json``, ``mesh.ply`` (where the mapping stage saves
one), ``birdseye.png``, ``osiris.rrd`` (rerun), ``results_bag/`` (every /osiris/* message, MCAP:
Foxglove, ``ros2 bag play``), ``osiris.rviz``, ``logs/``, ``run.json`` (launcher summary) and
``summary.json`` (evaluation; also the last line printed).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402

from msg_adapters.poses import odometry_to_matrix  # noqa: E402
from msg_adapters.stamps import stamp_to_ns  # noqa: E402
from osiris_ros import pipeline, settings  # noqa: E402
from osiris_ros.eval import metrics  # noqa: E402
from osiris_ros.eval.mapping import VisiblePlants, keyframes  # noqa: E402
from osiris_ros.eval.observed import headline_metrics, observed_truth  # noqa: E402
from osiris_ros.eval.trajectory import trajectory_errors  # noqa: E402
from osiris_ros.graph.scene_graph import Layer  # noqa: E402
from osiris_ros.graph.updater import UpdaterConfig  # noqa: E402
from osiris_ros.launching import PipelineError  # noqa: E402
from osiris_ros.mapping.mapper import MapperConfig  # noqa: E402
from osiris_ros.nodes.keyframe_node import KeyframeNodeConfig  # noqa: E402
from osiris_ros.objects.clustering import ClusteringConfig  # noqa: E402
from osiris_ros.odometry.offline import ground_truth as ground_truth_trajectory  # noqa: E402
from osiris_ros.odometry.vo import VOConfig  # noqa: E402
from osiris_ros.perception.sim_truth import SimulatorTruth  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402
from osiris_ros.viz.run_outputs import make_outputs  # noqa: E402

RADIUS_M = 0.5  # the paper's match radius for plants
OBSERVED_AT = ("keyframes", "views")
# The observed part is what the camera saw, the same for every run of the bag whatever its
# perception: the truth's produce surface in view of the keyframes (exact depth, within
# mapping_node's tsdf.max_depth, seen from two keyframes: eval/mapping.py VisiblePlants; with
# --observed-at views, of the frames at the views' spacing, which the mapping integrates too), a plant
# once that surface covers clustering_node's smallest plant, a line once it has
# scene_graph_node's farm.min_line_plants of them (eval/observed.py). All from the run's params files.


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    import importlib.util

    spec = importlib.util.spec_from_file_location("osiris_launch_script", ROOT / "scripts" / "launch.py")
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default=str(ROOT / "config" / "farms" / "demo.yaml"))
    p.add_argument("--data", default=str(ROOT / "data" / "demo"), help="demo run directory (made if missing)")
    p.add_argument("--exact", action="store_true",
                   help="depth and semantics from the simulator's truth (perfect inputs), not the product's")
    p.add_argument("--no-rrd", action="store_true", help="skip the rerun recording (the slowest output)")
    p.add_argument("--observed-at", choices=OBSERVED_AT, default="keyframes",
                   help="the observed part is what frames this far apart saw: keyframes (keyframe_node's "
                        "keyframes.* spacing) or views (its views.* spacing: every frame the mapping "
                        "integrates)")
    launch.add_arguments(p, out_default=str(ROOT / "out"))
    p.set_defaults(rate=None, semantics=pipeline.DEFAULT_SEMANTICS)
    args = p.parse_args(argv)
    args.lockstep = args.rate is None  # the demo runs lock-step unless a rate is asked for
    args.rate = 1.0 if args.rate is None else args.rate
    if args.exact:
        args.depth = args.semantics = "ground_truth"
    args.launch = launch
    return args


def make_demo_data(profile: str, data: Path) -> None:
    """Run scripts/make_farm_bag.py (it returns at once when ``data`` is complete)."""
    cmd = [sys.executable, str(ROOT / "scripts" / "make_farm_bag.py"), "--profile", profile,
           "--out", str(data), "--compressed"]
    status = subprocess.run(cmd).returncode
    if status:
        raise SystemExit(status)  # make_farm_bag said why


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    # A demo talks to nobody else: a DDS domain of its own unless one is set (shared machines).
    os.environ.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 31))  # the tests use 1-200
    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    make_demo_data(args.profile, data)
    t_data = time.monotonic() - t0
    if args.no_record:
        raise SystemExit("demo: the evaluation reads the results bag; do not pass --no-record")
    try:
        result = args.launch.launch(args, str(data / "bag"))
    except (ValueError, PipelineError) as err:
        raise SystemExit(f"demo: {err}") from None
    if not result.produced:
        raise SystemExit(f"demo: no scene graph was produced; see {out / 'logs'}")
    t_eval = time.monotonic()
    summary = {"depth_backend": args.depth, "semantics_backend": args.semantics,
               "mode": "lock-step" if args.lockstep else f"rate {args.rate:g}", "composed": args.composed,
               "odometry_frames": result.odometry_frames, "frames": result.frames_in_bag}
    params = [Path(args.params or pipeline.default_params_file()), out / "launch_params.yaml"]
    summary.update(evaluate(result.graph_path, data, result.results_bag, params, args.observed_at))
    summary["timing_s"] = {"demo_data": round(t_data, 1), "pipeline": round(result.wall_s, 1),
                           "bag_played": round(result.play_s, 1),
                           "evaluation": round(time.monotonic() - t_eval, 1),
                           "total": round(time.monotonic() - t0, 1)}
    summary["stages"] = [s.as_dict() for s in result.stages]
    t_viz = time.monotonic()
    title = f"Osiris demo: {args.depth} depth, {args.semantics} semantics ({summary['mode']})"
    truth = json.loads((data / "ground_truth.json").read_text())
    make_outputs(out, title, rrd=not args.no_rrd, truth_lines=[ln["points"] for ln in truth["lines"]],
                 screenshot=not args.no_rrd)
    summary["timing_s"]["pictures"] = round(time.monotonic() - t_viz, 1)
    summary["timing_s"]["total"] = round(time.monotonic() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(outputs_text(out))
    print(evaluation_text(summary))
    print(json.dumps(summary))
    return 0


def odometry_from_bag(bag_path: Path) -> list[tuple[int, np.ndarray]]:
    """The run's odometry (stamp, 4x4), in stamp order, from the results bag."""
    odometry = []
    with BagSource(bag_path) as bag:
        for m in bag.messages(["/osiris/odometry"]):
            msg = bag.deserialize(m.cdr, m.msgtype)
            odometry.append((stamp_to_ns(msg.header.stamp), odometry_to_matrix(msg)))
    odometry.sort(key=lambda item: item[0])
    return odometry


def seen_produce(data: Path, params_files: list[Path], at: str = "keyframes") -> np.ndarray:
    """The produce surface the camera saw (voxel centres), with the run's keyframe (``at`` views: view)
    and mapping parameters: exact depth at the true poses of frames that far apart, so the same for
    every perception."""
    spacing = node_config(VOConfig, "keyframe_node", params_files).keyframes
    if at == "views":
        views = node_config(KeyframeNodeConfig, "keyframe_node", params_files).views
        spacing = views if views.min_translation_m > 0 else spacing
    tsdf = node_config(MapperConfig, "mapping_node", params_files).tsdf
    truth = SimulatorTruth(data / "farm")
    camera = truth.farm.camera
    visible = VisiblePlants(tsdf.voxel_size, tsdf.max_depth)
    for frame in keyframes(data, truth, "ground_truth", spacing.min_translation_m, spacing.min_rotation_deg):
        visible.add(frame, camera)
    return visible.points()


def node_config(config_cls: type, node: str, params_files: list[Path]):
    """``config_cls`` as ``node`` built it from the run's params files (later files win)."""
    import yaml

    values: dict = {}

    def flatten(d: dict, prefix: str = "") -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                flatten(v, f"{prefix}{k}.")
            else:
                values[f"{prefix}{k}"] = v

    for path in params_files:
        doc = yaml.safe_load(path.read_text()) if path.is_file() else None
        for key, body in (doc or {}).items():
            if key.split("/")[-1] == node:
                flatten((body or {}).get("ros__parameters", {}))
    known = {p.name for p in settings.parameters(config_cls)}
    return settings.build(config_cls, {k: v for k, v in values.items() if k in known})


def outputs_text(out: Path) -> str:
    """What the run left in OUT, one line each."""
    items = {
        "scene_graph.json": "the scene graph (osiris_scene_graph/1; Spark-DSG loads it)",
        "mesh.ply": "the mesh (PLY)",
        "birdseye.png": "bird's-eye picture: sections, rows, lines, plants by line, path graph",
        "osiris.rrd": "rerun recording over time: `rerun osiris.rrd`",
        "rerun.png": "what the rerun viewer shows of it at the end of the run",
        "results_bag": "every /osiris/* message (MCAP): Foxglove, or `ros2 bag play` + RViz",
        "osiris.rviz": "RViz set-up: `rviz2 -d osiris.rviz`",
        "run.json": "the launcher's per-stage summary",
        "summary.json": "this evaluation",
        "logs": "every node's log",
    }
    lines = [f"outputs in {out}/:"]
    for name, what in items.items():
        path = out / name
        if path.exists():
            size = sum(f.stat().st_size for f in path.rglob("*")) if path.is_dir() else path.stat().st_size
            lines.append(f"  {name:<17} {size / 1e6:8.1f} MB  {what}")
        else:
            lines.append(f"  {name:<17} {'missing':>11}  {what}")
    return "\n".join(lines)


def evaluation_text(summary: dict) -> str:
    """The evaluation as a few lines a person reads."""
    lines = [f"evaluation ({summary['depth_backend']} depth, {summary['semantics_backend']} semantics, "
             f"{summary['mode']}):"]
    observed = f"observed ({summary.get('observed_at', 'keyframes')})"
    width = max(13, len(observed))
    for key, what in (("metrics", "scored"), ("metrics_observed", observed),
                      ("metrics_whole_farm", "whole farm")):
        m = summary[key]
        o, ln, r, s = m["objects"], m["lines"], m["rows"], m["sections"]
        lines.append(
            f"  {what:<{width}} plants {o['found']:5.1f} % found / {o['correct']:5.1f} % correct / "
            f"{o['distinct']:5.1f} % distinct ({o['n_est']} est, {o['n_gt']} true); "
            f"lines P {ln['precision']:.2f} R {ln['recall']:.2f}; "
            f"rows P {r['precision']:.2f} R {r['recall']:.2f}; "
            f"sections {'exact' if s['exact'] else 'NOT exact'}")
    lines.append("  (scored: found and recall of the observed part, correct, distinct and precision against "
                 "the whole farm; eval/observed.py headline_metrics; distinct: estimates paired one-to-one "
                 "with a true plant)")
    odo = summary["odometry"]
    lines.append(f"  {'odometry':<{width}} {summary['odometry_frames']} of {summary['frames']} frames; ATE "
                 f"{odo['ate_rmse_m']:.3f} m aligned ({odo['ate_pct_distance']:.2f} % of the distance), "
                 f"{odo['ate_rmse_unaligned_m']:.3f} m unaligned")
    t = summary["timing_s"]
    lines.append(f"timing: demo data {t['demo_data']} s, pipeline {t['pipeline']} s (bag played in "
                 f"{t['bag_played']} s), evaluation {t['evaluation']} s, pictures and recording "
                 f"{t.get('pictures', 0)} s, total {t['total']} s")
    return "\n".join(lines)


def evaluate(graph_path: Path, data: Path, results_bag: Path, params_files: list[Path],
             observed_at: str = "keyframes") -> dict:
    """The paper's metrics over the observed plants (what the frames ``observed_at`` saw) and the
    whole farm, and the odometry's ATE."""
    odometry = odometry_from_bag(results_bag)
    graph_doc = json.loads(graph_path.read_text())
    truth = json.loads((data / "ground_truth.json").read_text())
    clustering = node_config(ClusteringConfig, "clustering_node", params_files)
    farm = node_config(UpdaterConfig, "scene_graph_node", params_files).farm
    observed = observed_truth(truth, seen_produce(data, params_files, observed_at), clustering.min_vertices,
                              farm.min_line_plants)
    layers = [n["layer"] for n in graph_doc["nodes"]]
    counts = {layer.name.lower(): layers.count(int(layer)) for layer in Layer}
    with BagSource(data / "bag") as bag:
        gt_stamps, gt_poses = ground_truth_trajectory(bag, "/ground_truth/odom")
    stamps = np.array([s for s, _ in odometry], np.int64)
    scores = {"metrics_observed": metrics.evaluate(graph_doc, observed, RADIUS_M),
              "metrics_whole_farm": metrics.evaluate(graph_doc, truth, RADIUS_M)}
    return {
        "layers": counts,
        "observed_at": observed_at,
        "observed_plants": len(observed["plants"]),
        "farm_plants": len(truth["plants"]),
        "metrics": headline_metrics(scores["metrics_observed"], scores["metrics_whole_farm"]),
        **scores,
        "odometry": trajectory_errors(stamps, [T for _, T in odometry], gt_stamps, gt_poses),
    }


if __name__ == "__main__":
    sys.exit(main())
