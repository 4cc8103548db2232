#!/usr/bin/env python3
"""Offline layers 1-6 on ground-truth perception: plants, planting lines, rows, sections of a farm run.

From a farm run directory (``scripts/make_farm_bag.py`` output: ``bag/``, ``farm/``,
``ground_truth.json``), without DDS:

1. keyframe poses: every ``--keyframe-distance`` metres along ``/ground_truth/odom`` of the bag, or
   the ``/osiris/keyframe/pose`` messages of ``--keyframes BAG`` (e.g. a recording of keyframe_node);
2. per keyframe, the simulator's exact depth and semantics at the left camera
   (``perception/sim_truth.py``), back-projected and reduced to labelled voxel vertices with stable
   ids (``mapping/voxel_vertices.py``: what mapping_node publishes);
3. Euclidean clustering + merging into plant objects (``objects/clustering.py``: clustering_node's
   core) and the scene-graph update with scene-level reasoning (``graph/updater.py``:
   scene_graph_node's core);
4. saves ``scene_graph.json`` and prints the paper's metrics against ``ground_truth.json``
   (``osiris_ros/eval/metrics.py``) twice: over the plants the camera observed -- those with at
   least the clustering's smallest plant (``min_plant_area``) of produce vertices inside their true
   box, fewer cannot form an object by construction -- and over every plant of the farm (a short
   drive sees part of it).

The last line printed is a JSON summary (metrics, layer counts, per-keyframe timings).

    .venv/bin/python scripts/run_gt_pipeline.py /tmp/demo [--out /tmp/demo/scene_graph.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from msg_adapters.poses import odometry_to_matrix, pose_stamped_to_matrix  # noqa: E402
from msg_adapters.stamps import stamp_to_ns  # noqa: E402
from osiris_ros.eval.metrics import evaluate  # noqa: E402
from osiris_ros.eval.observed import FinalVertices, observed_truth  # noqa: E402
from osiris_ros.graph import json_io  # noqa: E402
from osiris_ros.graph.scene_graph import Layer  # noqa: E402
from osiris_ros.graph.updater import SceneGraphUpdater  # noqa: E402
from osiris_ros.mapping.voxel_vertices import VoxelVertexMap, VoxelVerticesConfig  # noqa: E402
from osiris_ros.objects import messages  # noqa: E402
from osiris_ros.objects.clustering import ClusteringConfig, ObjectSegmenter  # noqa: E402
from osiris_ros.perception.sim_truth import SimulatorTruth  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402

GT_ODOM_TOPIC = "/ground_truth/odom"
KEYFRAME_POSE_TOPIC = "/osiris/keyframe/pose"


def odometry_keyframes(bag: Path, distance: float, T_base_cam: np.ndarray) -> list[tuple[int, np.ndarray]]:  # noqa: N803
    """(stamp ns, T_odom_cam) every ``distance`` metres travelled along the ground-truth odometry."""
    out: list[tuple[int, np.ndarray]] = []
    travelled, last = 0.0, None
    with BagSource(bag) as src:
        for m in src.messages([GT_ODOM_TOPIC]):
            msg = src.deserialize(m.cdr, m.msgtype)
            T = odometry_to_matrix(msg)  # noqa: N806
            if last is not None:
                travelled += float(np.linalg.norm(T[:3, 3] - last))
            last = T[:3, 3]
            if not out or travelled >= distance:
                out.append((stamp_to_ns(msg.header.stamp), T @ T_base_cam))
                travelled = 0.0
    if not out:
        raise SystemExit(f"{bag}: no {GT_ODOM_TOPIC} messages; is this a make_farm_bag.py run?")
    return out


def recorded_keyframes(bag: Path) -> list[tuple[int, np.ndarray]]:
    """(stamp ns, T_odom_cam) of every recorded keyframe pose (left optical frame in odom)."""
    with BagSource(bag) as src:
        out = []
        for m in src.messages([KEYFRAME_POSE_TOPIC]):
            msg = src.deserialize(m.cdr, m.msgtype)
            out.append((stamp_to_ns(msg.header.stamp), pose_stamped_to_matrix(msg)))
    if not out:
        raise SystemExit(f"{bag}: no {KEYFRAME_POSE_TOPIC} messages")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="farm run directory (bag/, farm/, ground_truth.json)")
    ap.add_argument("--out", type=Path, help="scene graph JSON (default RUN/scene_graph.json)")
    ap.add_argument("--keyframe-distance", type=float, default=1.0, help="m between keyframes")
    ap.add_argument("--keyframes", type=Path, help="bag with /osiris/keyframe/pose to use instead")
    ap.add_argument("--voxel-size", type=float, default=VoxelVerticesConfig.voxel_size)
    ap.add_argument("--stride", type=int, default=VoxelVerticesConfig.stride)
    ap.add_argument("--max-depth", type=float, default=VoxelVerticesConfig.max_depth)
    ap.add_argument("--cluster-tolerance", type=float, default=ClusteringConfig.cluster_tolerance)
    ap.add_argument("--plant-separation", type=float, default=ClusteringConfig.plant_separation)
    ap.add_argument("--radius", type=float, default=0.5, help="m, % found / % correct radius")
    a = ap.parse_args()

    truth = SimulatorTruth(a.run / "farm")
    farm = truth.farm
    keyframes = (
        recorded_keyframes(a.keyframes)
        if a.keyframes
        else odometry_keyframes(a.run / "bag", a.keyframe_distance, farm.T_base_camera)
    )
    vmap = VoxelVertexMap(VoxelVerticesConfig(a.voxel_size, a.max_depth, a.stride))
    segmenter = ObjectSegmenter(
        ClusteringConfig(cluster_tolerance=a.cluster_tolerance, plant_separation=a.plant_separation,
                         vertex_spacing=a.voxel_size)
    )
    updater = SceneGraphUpdater()
    t_render, t_cluster, t_graph, n_vertices = [], [], [], []
    final = FinalVertices()  # last state of every vertex
    for stamp_ns, T_odom_cam in keyframes:  # noqa: N806
        t0 = time.perf_counter()
        depth, labels = truth.render(T_odom_cam, farm.camera)
        vertices = vmap.integrate(depth, labels, farm.camera, T_odom_cam)
        t1 = time.perf_counter()
        update = segmenter.process(vertices.points, vertices.labels, vertices.ids, stamp_ns)
        t2 = time.perf_counter()
        updater.update(stamp_ns, None, messages.from_update(update, stamp_ns))
        t3 = time.perf_counter()
        t_render.append(t1 - t0)
        t_cluster.append(t2 - t1)
        t_graph.append(t3 - t2)
        n_vertices.append(len(vertices.ids))
        final.add(vertices.ids, vertices.points, vertices.labels)

    out = a.out or a.run / "scene_graph.json"
    graph = updater.graph
    json_io.save(graph, out, stamp_ns=keyframes[-1][0])
    truth_doc = json.loads((a.run / "ground_truth.json").read_text())
    graph_doc = json_io.to_json(graph)
    seen = final.points(segmenter.config.produce_labels)
    observed = observed_truth(truth_doc, seen, segmenter.config.min_vertices,
                              updater.config.farm.min_line_plants)
    scores = evaluate(graph_doc, observed, a.radius)
    scores_all = evaluate(graph_doc, truth_doc, a.radius)
    counts = {layer.name.lower(): graph.num_nodes(layer) for layer in Layer}

    def ms(t: list[float]) -> dict:
        return {"mean": round(1e3 * float(np.mean(t)), 1), "p95": round(1e3 * float(np.percentile(t, 95)), 1)}

    summary = {
        "run": str(a.run),
        "graph": str(out),
        "keyframes": len(keyframes),
        "vertices_per_keyframe": int(np.mean(n_vertices)),
        "counts": counts,
        "observed_plants": len(observed["plants"]),
        "farm_plants": len(truth_doc["plants"]),
        "metrics": scores,
        "metrics_all_plants": {k: scores_all[k] for k in ("objects", "lines", "rows", "sections")},
        "ms_per_keyframe": {
            "render_backproject": ms(t_render),
            "clustering": ms(t_cluster),
            "graph_update_reasoning": ms(t_graph),
        },
    }
    print(f"{len(keyframes)} keyframes -> {counts}")
    o = scores["objects"]
    print(
        f"plants at {a.radius} m: found {o['found']:.1f} % correct {o['correct']:.1f} % "
        f"({o['n_est']} estimated, {o['n_gt']} observed of {len(truth_doc['plants'])} in the farm)"
    )
    for k in ("lines", "rows", "sections"):
        print(f"{k}: {scores[k]}")
    print(f"ms per keyframe: {summary['ms_per_keyframe']}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
