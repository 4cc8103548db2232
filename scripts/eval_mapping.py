#!/usr/bin/env python3
"""Accuracy of the mapping stage (layers 1-2) on a simulated farm run, offline (no DDS).

Replays the run's keyframes and views (ground-truth poses selected with keyframe_node's thresholds:
``views.*`` between the keyframes, as keyframe_node publishes them for the mapping) with exact or
SGBM depth and the simulator's semantics through the mapping stage object
(``osiris_ros.mapping.mapper.Mapper``, what mapping_node runs), then scores against what the
keyframes alone saw (the visible surface and the observed plants, as ``scripts/run_demo.py``):

* the whole run's mesh against the farm model: vertex distance to the true surfaces (median, in
  voxels too), label accuracy against the class of the nearest true face, produce-label precision
  and recall, and how much of the produce surface the keyframes saw is covered by produce vertices
  (per visible plant: covered when half of its seen surface has a produce vertex within 1.5 voxels);
* with ``--scene`` (default on), the layers above as the pipeline builds them from the mapper's
  vertex updates: plant clustering (``objects/clustering.py``) and the scene-graph updater with
  planting lines and rows, with the paper's metrics as ``scripts/run_demo.py`` reports them (found
  and recall of the observed part, correct and precision against the whole farm:
  ``eval/observed.py`` headline_metrics; ``scene_observed`` all of the observed part);
* the path graph (layer 2, unless ``--no-paths``): nodes with clearance >= the minimum, inside the
  traversable lanes, edges crossing a planting line, coverage of each driven lane by one connected
  chain (``osiris_ros/eval/paths.py``).

    scripts/eval_mapping.py --bag data/demo [--depth sgbm] [--semantics ground_truth]

The last line printed is the JSON summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from osiris_ros.eval import metrics  # noqa: E402
from osiris_ros.eval.mapping import DEPTH_SOURCES, VisiblePlants, keyframes, mesh_accuracy  # noqa: E402
from osiris_ros.eval.observed import headline_metrics, observed_truth  # noqa: E402
from osiris_ros.eval.paths import path_metrics  # noqa: E402
from osiris_ros.graph import json_io  # noqa: E402
from osiris_ros.graph.updater import SceneGraphUpdater  # noqa: E402
from osiris_ros.mapping.mapper import Mapper, MapperConfig  # noqa: E402
from osiris_ros.mapping.tsdf import TsdfConfig  # noqa: E402
from osiris_ros.objects import messages  # noqa: E402
from osiris_ros.objects.clustering import ClusteringConfig, ObjectSegmenter  # noqa: E402
from osiris_ros.odometry.keyframes import ViewConfig  # noqa: E402
from osiris_ros.perception.sim_truth import SimulatorTruth  # noqa: E402
from osiris_ros.semantics import CLASSES  # noqa: E402

RADIUS_M = 0.5  # the paper's match radius for plants


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", type=Path, required=True,
                   help="farm run directory (bag/, farm/, ground_truth.json) or its bag/")
    p.add_argument("--depth", choices=DEPTH_SOURCES, default="ground_truth")
    p.add_argument("--semantics", choices=("ground_truth",), default="ground_truth",
                   help="class images (only the simulator's truth for now)")
    p.add_argument("--keyframe-distance", type=float, default=0.4, help="m (keyframe_node's threshold)")
    p.add_argument("--keyframe-rotation", type=float, default=12.0, help="deg (keyframe_node's threshold)")
    p.add_argument("--view-distance", type=float, default=ViewConfig.min_translation_m,
                   help="m between the views the mapping also integrates (keyframe_node's views.*; "
                        "0 = keyframes only)")
    p.add_argument("--view-rotation", type=float, default=ViewConfig.min_rotation_deg, help="deg (views.*)")
    p.add_argument("--limit", type=int, help="first N keyframes only")
    p.add_argument("--voxel-size", type=float, default=TsdfConfig.voxel_size)
    p.add_argument("--no-paths", action="store_true", help="skip layer 2 (ESDF, GVD, path graph)")
    p.add_argument("--no-scene", action="store_true", help="skip clustering and the scene graph")
    p.add_argument("--mesh-out", type=Path, help="write the whole run's mesh as PLY here")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="TsdfConfig overrides, e.g. min_weight=2 edge_margin_px=4")
    return p.parse_args()


def tsdf_config(args: argparse.Namespace) -> TsdfConfig:
    fields = {"voxel_size": args.voxel_size, "num_classes": len(CLASSES)}
    for item in args.set:
        key, _, value = item.partition("=")
        if key not in TsdfConfig.__dataclass_fields__:
            raise SystemExit(f"--set {item}: TsdfConfig has no field {key!r}")
        fields[key] = type(getattr(TsdfConfig(), key))(value)
    return TsdfConfig(**fields)


def main() -> int:
    args = parse_args()
    run = args.bag if (args.bag / "bag").is_dir() else args.bag.parent
    if not (run / "farm").is_dir() or not (run / "ground_truth.json").is_file():
        raise SystemExit(f"--bag {args.bag}: expected a farm run directory (bag/, farm/, ground_truth.json)")
    config = MapperConfig(tsdf=tsdf_config(args), build_paths=not args.no_paths)
    mapper = Mapper(config)
    truth = SimulatorTruth(run / "farm")
    farm = truth.farm
    truth_doc = json.loads((run / "ground_truth.json").read_text())
    visible = VisiblePlants(config.tsdf.voxel_size, config.tsdf.max_depth)
    clustering = ClusteringConfig(vertex_spacing=config.tsdf.voxel_size)  # areas at this mesh's spacing
    segmenter = None if args.no_scene else ObjectSegmenter(clustering)
    updater = SceneGraphUpdater() if not args.no_scene else None
    times: dict[str, list[float]] = {}
    places = []
    trajectory_xy: list[np.ndarray] = []
    scene_errors: list[str] = []
    n = 0
    t0 = time.monotonic()
    last_stamp = 0
    visible_stamps = []  # the keyframes: what the camera saw is scored at them
    seen_at = (args.keyframe_distance, args.keyframe_rotation, args.limit)
    for kf in keyframes(run, truth, "ground_truth", *seen_at):
        visible.add(kf, farm.camera)
        visible_stamps.append(kf.stamp_ns)
    views = 0 < args.view_distance < args.keyframe_distance
    spacing = (args.view_distance, args.view_rotation) if views else (args.keyframe_distance,
                                                                       args.keyframe_rotation)
    for kf in keyframes(run, truth, args.depth, *spacing):
        if args.limit and kf.stamp_ns > visible_stamps[-1]:  # (the first N keyframes' stretch of the run)
            break
        update = mapper.process(kf.depth, kf.labels, farm.camera.K, kf.T_odom_cam, kf.stamp_ns)
        for k, v in update.timings_ms.items():
            times.setdefault(k, []).append(v)
        places.extend(update.places.nodes)
        trajectory_xy.append(kf.T_odom_cam[:2, 3])
        v = update.vertices
        if segmenter is not None:
            obj = segmenter.process(v.points.astype(np.float64), v.labels, v.ids, kf.stamp_ns)
            try:
                updater.update(kf.stamp_ns, update.places, messages.from_update(obj, kf.stamp_ns))
            except (IndexError, ValueError) as exc:  # a failure of the reasoning is reported, not fatal
                scene_errors.append(f"keyframe {kf.stamp_ns}: {type(exc).__name__}: {exc}")
        last_stamp = kf.stamp_ns
        n += 1
    mesh = mapper.full_mesh()
    summary = {
        "run": str(run), "depth": args.depth, "semantics": args.semantics,
        "keyframes": len(visible_stamps), "depth_views": n,
        "voxel_size": config.tsdf.voxel_size, "seconds": round(time.monotonic() - t0, 1),
        "mesh": mesh_accuracy(farm, truth_doc, mesh.vertices, mesh.labels, visible.points(),
                              config.tsdf.voxel_size),
        "ms_per_keyframe_mean": {k: round(float(np.mean(v)), 1) for k, v in times.items()},
    }
    if mapper.places is not None:
        graph = mapper.places.graph
        positions = {n.id: np.asarray(n.position) for n in graph.nodes()}
        clearance = {n.id: n.clearance for n in graph.nodes()}
        min_clearance = mapper.places.config.paths.gvd.min_clearance
        pm = path_metrics(positions, clearance, graph.edges, truth_doc, min_clearance,
                          np.array(trajectory_xy))
        summary["paths"] = {**pm.as_dict(), "min_clearance_m": min_clearance,
                            "node_updates_published": len(places)}
    if updater is not None:
        graph_doc = json_io.to_json(updater.graph, stamp_ns=last_stamp)
        observed = observed_truth(truth_doc, visible.points(), segmenter.config.min_vertices,
                                  updater.config.farm.min_line_plants)
        seen = metrics.evaluate(graph_doc, observed, RADIUS_M)
        headline = headline_metrics(seen, metrics.evaluate(graph_doc, truth_doc, RADIUS_M))
        summary["scene_observed"] = {k: seen[k] for k in ("objects", "lines", "rows")}
        summary["scene"] = {k: headline[k] for k in ("objects", "lines", "rows")}
        summary["observed_plants"] = len(observed["plants"])
        summary["scene_errors"] = {"count": len(scene_errors), "first": scene_errors[:1]}
    if args.mesh_out:
        summary["mesh_ply"] = str(mapper.save_mesh(args.mesh_out))
    m = summary["mesh"]
    print(f"{len(visible_stamps)} keyframes ({n} depth views), {m['vertices']} mesh vertices: "
          f"median distance {m['distance_m']['median']} m "
          f"({m['distance_voxels_median']} voxels), labels {m['label_accuracy']}, produce precision "
          f"{m['produce_precision']} recall {m['produce_recall']}, visible plants covered "
          f"{m.get('visible_plants_covered')} of {m.get('visible_plants')}")
    if "scene" in summary:  # found and recall of the observed part, correct and precision of the whole farm
        o = summary["scene"]
        print(f"plants found {o['objects']['found']:.1f} % correct {o['objects']['correct']:.1f} % "
              f"({o['objects']['n_est']} estimated, {o['objects']['n_gt']} observed); lines {o['lines']}; "
              f"rows {o['rows']}")
    if "paths" in summary:
        pm = summary["paths"]
        lanes = ", ".join(f"lane {c['id']} {c['coverage']:.0%} ({c['components']} parts)"
                          for c in pm["lanes"])
        print(f"paths: {pm['nodes']} nodes, {pm['edges']} edges; clearance ok {pm['clearance_ok']:.0%}, "
              f"in lanes {pm['in_lanes']:.0%}, edges crossing lines {pm['crossing_edges']}; {lanes}")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
