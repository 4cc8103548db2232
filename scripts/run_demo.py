#!/usr/bin/env python3
"""The main job: build the scene graph of the demo farm with the Osiris nodes, and score it.

1. Generates the demo run on first use (synthetic ZED 2i bag + ground truth + farm model, in
   ``data/demo``; about a minute), then reuses it.
2. Starts the pipeline, one process per node, as ``ros2 run`` would on the robot:
   bag_player (lock-step) -> keyframe_node -> depth_node + segmentation_node -> mapping_node ->
   clustering_node -> scene_graph_node, all with ``config/osiris.yaml``.
3. Waits until the bag has played and the graph holds the last keyframe, stops the nodes with
   SIGINT (scene_graph_node saves ``OUT/scene_graph.json`` on shutdown) and evaluates the graph
   and the odometry against the ground truth.

Prints a summary and writes ``OUT/summary.json``; the last line is that JSON. Node logs go to
``OUT/logs``. Example: ``scripts/run_demo.sh --depth sgbm`` (stereo depth instead of exact depth).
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

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Empty, String  # noqa: E402

from msg_adapters.clouds import pointcloud2_to_array  # noqa: E402
from msg_adapters.poses import odometry_to_matrix  # noqa: E402
from msg_adapters.stamps import stamp_to_ns  # noqa: E402
from osiris_ros.eval import metrics  # noqa: E402
from osiris_ros.eval.observed import observed_truth  # noqa: E402
from osiris_ros.eval.trajectory import trajectory_errors  # noqa: E402
from osiris_ros.graph.scene_graph import Layer  # noqa: E402
from osiris_ros.launching import NodeGroup  # noqa: E402
from osiris_ros.nodes.qos import LATCHED_QOS, reliable_qos  # noqa: E402
from osiris_ros.objects.messages import parse_stamp  # noqa: E402
from osiris_ros.odometry.offline import ground_truth as ground_truth_trajectory  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402
from osiris_ros.semantics import PRODUCE_IDS  # noqa: E402

RADIUS_M = 0.5  # the paper's match radius for plants
MIN_OBJECT_VERTICES = 40  # clustering_node's min_cluster_size: a plant seen by fewer cannot be found
MIN_LINE_PLANTS = 4  # scene_graph_node's farm.min_line_plants: a line needs that many plants


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default=str(ROOT / "config" / "farms" / "demo.yaml"))
    p.add_argument("--data", default=str(ROOT / "data" / "demo"), help="demo run directory (made if missing)")
    p.add_argument("--out", default=str(ROOT / "out" / "demo"), help="scene graph, summary and logs")
    p.add_argument("--params", default=str(ROOT / "config" / "osiris.yaml"))
    p.add_argument("--depth", choices=("ground_truth", "sgbm"), default="ground_truth",
                   help="depth_node backend (semantics always come from the simulator's truth)")
    p.add_argument("--timeout", type=float, default=900.0, help="s before the run is abandoned")
    return p.parse_args()


def make_demo_data(profile: str, data: Path) -> None:
    """Run scripts/make_farm_bag.py (it returns at once when ``data`` is complete)."""
    cmd = [sys.executable, str(ROOT / "scripts" / "make_farm_bag.py"), "--profile", profile,
           "--out", str(data), "--compressed"]
    subprocess.run(cmd, check=True)


class Monitor:
    """Watches the pipeline from outside: odometry, keyframe stamps, the latched graph, end of bag."""

    def __init__(self, context) -> None:
        self.node = rclpy.create_node("osiris_demo_monitor", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.odometry: list[tuple[int, np.ndarray]] = []
        self.graph_stamp_ns: int | None = None
        self.graph_doc: dict | None = None
        self.done = False
        n = self.node
        n.create_subscription(Odometry, "/osiris/odometry", self._on_odom, reliable_qos(100))
        n.create_subscription(String, "/osiris/scene_graph", self._on_graph, LATCHED_QOS)
        n.create_subscription(Empty, "/bag_player/done", lambda _: setattr(self, "done", True), LATCHED_QOS)
        self.last_objects_ns: int | None = None
        n.create_subscription(String, "/osiris/objects", self._on_objects, reliable_qos(100))
        self.produce_points: list[np.ndarray] = []
        n.create_subscription(PointCloud2, "/osiris/mesh/updated_vertices", self._on_vertices,
                              reliable_qos(100))

    def _on_vertices(self, msg: PointCloud2) -> None:
        cloud = pointcloud2_to_array(msg)
        produce = np.isin(cloud["label"], list(PRODUCE_IDS))
        self.produce_points.append(np.stack([cloud[a][produce] for a in "xyz"], axis=1))

    def _on_odom(self, msg: Odometry) -> None:
        self.odometry.append((stamp_to_ns(msg.header.stamp), odometry_to_matrix(msg)))

    def _on_objects(self, msg: String) -> None:
        self.last_objects_ns = parse_stamp(json.loads(msg.data), "/osiris/objects")

    def _on_graph(self, msg: String) -> None:
        self.graph_doc = json.loads(msg.data)
        self.graph_stamp_ns = self.graph_doc.get("metadata", {}).get("stamp_ns")

    def spin_until(self, predicate, timeout: float, procs: NodeGroup) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.2)
            if predicate():
                return True
            dead = [p for p in procs.processes if p.poll() not in (None, 0)]
            if dead:
                tail = "\n".join(dead[0].log().splitlines()[-15:])
                raise SystemExit(f"demo: {dead[0].log_path.stem} exited with {dead[0].returncode}:\n{tail}")
        return False


def start_pipeline(group: NodeGroup, args: argparse.Namespace, data: Path, graph_path: Path) -> None:
    """Downstream nodes first, so that nothing the bag player sends is missed."""
    farm = f"farm_dir:={data / 'farm'}"
    overrides = {
        "scene_graph_node": [f"save_path:={graph_path}"],
        "clustering_node": [],
        "mapping_node": [],
        "segmentation_node": [farm],
        "depth_node": [farm, f"backend:={args.depth}"],
        "keyframe_node": ["compressed:=true", "reliable_sensors:=true"],  # lock-step replay: no frame lost
        "bag_player": [f"bag:={data / 'bag'}", "lockstep:=true", "wait_for_subscribers:=30.0"],
    }
    for node, params in overrides.items():
        ros_args = ["--ros-args", "--params-file", args.params, *(a for p in params for a in ("-p", p))]
        group.start(f"osiris_ros.nodes.{node}", ros_args, node)


def main() -> int:
    args = parse_args()
    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    make_demo_data(args.profile, data)
    graph_path = out / "scene_graph.json"
    graph_path.unlink(missing_ok=True)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.context.Context()
    rclpy.init(context=context)
    monitor = Monitor(context)
    t_start = time.monotonic()
    with NodeGroup(out / "logs", cwd=ROOT) as group:
        start_pipeline(group, args, data, graph_path)
        print(f"demo: pipeline started ({len(group.processes)} node processes, logs in {out / 'logs'})")
        if not monitor.spin_until(lambda: monitor.done, args.timeout, group):
            raise SystemExit(f"demo: the bag did not finish within {args.timeout} s")
        # Drain: the last keyframe's objects reach the graph shortly after the bag's end.
        monitor.spin_until(
            lambda: monitor.last_objects_ns is not None and monitor.graph_stamp_ns == monitor.last_objects_ns,
            60.0, group)
        t_pipeline = time.monotonic() - t_start
    context.try_shutdown()
    if not graph_path.is_file():
        raise SystemExit(f"demo: scene_graph_node did not save {graph_path}; see {out / 'logs'}")
    summary = {"pipeline_s": round(t_pipeline, 1), "total_s": round(time.monotonic() - t0, 1),
               "depth_backend": args.depth, "odometry_frames": len(monitor.odometry)}
    produce = np.concatenate(monitor.produce_points) if monitor.produce_points else np.zeros((0, 3))
    summary.update(evaluate(graph_path, data, produce, monitor.odometry))
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
    return 0


def evaluate(graph_path: Path, data: Path, produce: np.ndarray,
             odometry: list[tuple[int, np.ndarray]]) -> dict:
    """The paper's metrics over the observed plants and the whole farm, and the odometry's ATE."""
    graph_doc = json.loads(graph_path.read_text())
    truth = json.loads((data / "ground_truth.json").read_text())
    observed = observed_truth(truth, produce, MIN_OBJECT_VERTICES, MIN_LINE_PLANTS)
    layers = [n["layer"] for n in graph_doc["nodes"]]
    counts = {layer.name.lower(): layers.count(int(layer)) for layer in Layer}
    with BagSource(data / "bag") as bag:
        gt_stamps, gt_poses = ground_truth_trajectory(bag, "/ground_truth/odom")
    stamps = np.array([s for s, _ in odometry], np.int64)
    return {
        "layers": counts,
        "observed_plants": len(observed["plants"]),
        "farm_plants": len(truth["plants"]),
        "metrics_observed": metrics.evaluate(graph_doc, observed, RADIUS_M),
        "metrics_whole_farm": metrics.evaluate(graph_doc, truth, RADIUS_M),
        "odometry": trajectory_errors(stamps, [T for _, T in odometry], gt_stamps, gt_poses),
    }


if __name__ == "__main__":
    sys.exit(main())
