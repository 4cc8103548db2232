"""Faults of issue 12 met by scene_graph_node and clustering_node, as real nodes over DDS.

Each input here stopped a node or lost the graph before: JSON nested 10^5 deep (RecursionError), a
plant at x = 1e300 (IndexError in CORAL), an object id 2^64 (OverflowError), a box of +-1e308 (the
save at shutdown failed, the graph was lost), an older stamp moving the graph's stamp backwards, a
restart overwriting the saved graph with an empty one, save_path in a missing folder found only at
shutdown, a point at 1e30 becoming a plant, labels above 255 wrapping to uint8.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_graph_nodes import farm_objects_json, make_executor, sphere, spin_until, wait_for_log

from osiris_ros.graph import json_io
from osiris_ros.graph.scene_graph import Layer

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]


def bad_objects(good: str) -> dict[str, str]:
    doc = json.loads(good)
    first = doc["objects"][0]

    def with_first(**changes) -> str:
        return json.dumps({**doc, "objects": [{**first, **changes}, *doc["objects"][1:]]})

    return {
        "nested": '{"schema": "osiris_objects/1", "x": ' + "[" * 100_000 + "]" * 100_000 + "}",
        "far plant": with_first(position=[1e300, 0.0, 0.5], centroid=[1e300, 0.0, 0.5]),
        "id 2^64": with_first(id=2**64),
        "huge box": with_first(bbox_min=[-1e308] * 3, bbox_max=[1e308] * 3),
    }


def test_scene_graph_node_survives_bad_objects_and_keeps_stamps_forward(ros_context, spawn_node, tmp_path):
    import rclpy
    from std_msgs.msg import String

    from osiris_ros.nodes.qos import LATCHED_QOS, history_qos

    save = tmp_path / "graph.json"
    proc = spawn_node("osiris_ros.nodes.scene_graph_node",
                      ["--ros-args", "-p", "join_timeout:=0.0", "-p", f"save_path:={save}"])
    node = rclpy.create_node("test_faults_client", context=ros_context)
    ex = make_executor(ros_context, node)
    pub = node.create_publisher(String, "/osiris/objects", history_qos())
    graphs: list[dict] = []
    node.create_subscription(String, "/osiris/scene_graph", lambda m: graphs.append(json.loads(m.data)),
                             LATCHED_QOS)
    spin_until(ex, lambda: pub.get_subscription_count() > 0, 30, "scene_graph_node")
    good = farm_objects_json(7_000_000_000)
    bad = bad_objects(good)
    for text in bad.values():
        pub.publish(String(data=text))
    pub.publish(String(data=good))
    spin_until(ex, lambda: graphs and graphs[-1]["metadata"]["stamp_ns"] == 7_000_000_000, 60, "the graph")
    older = farm_objects_json(5_000_000_000)  # an update older than the graph: refused
    pub.publish(String(data=older))
    pub.publish(String(data=farm_objects_json(8_000_000_000)))
    spin_until(ex, lambda: graphs[-1]["metadata"]["stamp_ns"] == 8_000_000_000, 60, "the next graph")
    stamps = [g["metadata"]["stamp_ns"] for g in graphs]
    assert stamps == sorted(stamps) and 5_000_000_000 not in stamps
    log = proc.log()
    assert "JSON nested too deeply (expected at most 32 levels)" in log
    assert "objects[0].position: expected coordinates within 100000 m of the origin" in log
    assert "objects[0].id: expected an integer in [0, 9223372036854775807], got 18446744073709551616" in log
    assert "objects[0].bbox_min: expected coordinates within 100000 m" in log
    assert "update refused: stamp 5000000000 is not after the last released keyframe 8000000000" in log \
        or "update refused: stamp 5000000000 is not after the last released keyframe 7000000000" in log
    assert proc.poll() is None and "cannot start" not in log  # run-time errors are not start-up errors
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 0, proc.log()
    graph = json_io.load(save)  # the save at shutdown works: nothing out of range got in
    assert graph.num_nodes(Layer.PLANTS) == 18
    assert json.loads(save.read_text())["metadata"]["stamp_ns"] == 8_000_000_000
    node.destroy_node()


def test_restart_reloads_the_saved_graph_and_never_empties_it(ros_context, spawn_node, tmp_path):
    import rclpy
    from std_msgs.msg import String

    from osiris_ros.graph.updater import SceneGraphUpdater
    from osiris_ros.nodes.qos import LATCHED_QOS
    from osiris_ros.objects import messages

    save = tmp_path / "graph.json"
    updater = SceneGraphUpdater()
    updater.update(7_000_000_000, None, messages.from_json(farm_objects_json(7_000_000_000)))
    json_io.save(updater.graph, save, stamp_ns=7_000_000_000)
    saved = save.read_text()
    proc = spawn_node("osiris_ros.nodes.scene_graph_node", ["--ros-args", "-p", f"save_path:={save}"])
    node = rclpy.create_node("test_reload_client", context=ros_context)
    ex = make_executor(ros_context, node)
    got: list[str] = []
    node.create_subscription(String, "/osiris/scene_graph", lambda m: got.append(m.data), LATCHED_QOS)
    spin_until(ex, lambda: got, 30, "the reloaded graph, latched")
    assert json_io.from_json(json.loads(got[-1])) == updater.graph  # same ids, attributes, edges
    wait_for_log(proc, f"from {save}, stamp 7000000000", 10)
    proc.send_signal(signal.SIGINT)  # stopped before any input
    assert proc.wait(timeout=30) == 0, proc.log()
    assert json_io.load(save) == updater.graph and json.loads(save.read_text()) == json.loads(saved)
    node.destroy_node()


def test_save_path_in_a_missing_folder_is_a_startup_error(tmp_path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.scene_graph_node", "--ros-args", "-p",
         f"save_path:={tmp_path / 'nowhere' / 'graph.json'}"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "save_path=" in lines[0] and "does not exist" in lines[0]


def test_clustering_node_rejects_far_points_and_labels_above_255(ros_context, spawn_node):
    import rclpy
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from msg_adapters.clouds import array_to_pointcloud2
    from msg_adapters.stamps import make_header
    from osiris_ros.nodes.qos import history_qos, reliable_qos

    proc = spawn_node("osiris_ros.nodes.clustering_node")
    node = rclpy.create_node("test_cloud_client", context=ros_context)
    ex = make_executor(ros_context, node)
    got: list[dict] = []
    on_objects = lambda m: got.append(json.loads(m.data))  # noqa: E731
    node.create_subscription(String, "/osiris/objects", on_objects, history_qos())
    pub = node.create_publisher(PointCloud2, "/osiris/mesh/updated_vertices", reliable_qos())
    spin_until(ex, lambda: pub.get_subscription_count() > 0, 30, "clustering_node")

    def cloud(pts, labels, label_type="u1"):
        fields = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", label_type), ("id", "u4")]
        c = np.zeros(len(pts), dtype=fields)
        c["x"], c["y"], c["z"] = np.asarray(pts).T
        c["label"], c["id"] = labels, np.arange(len(pts))
        return c

    bush = sphere((1.0, 0.0, 0.6))
    far = bush + np.array([1e30, 0.0, 0.0])
    pub.publish(array_to_pointcloud2(cloud(far, 3), make_header(1_000_000_000, "odom")))
    pub.publish(array_to_pointcloud2(cloud(bush, 3 + 256, "u2"), make_header(2_000_000_000, "odom")))
    pub.publish(array_to_pointcloud2(cloud(bush, 3), make_header(3_000_000_000, "odom")))
    spin_until(ex, lambda: got, 30, "objects")
    assert len(got) == 1 and len(got[0]["objects"]) == 1  # only the good cloud made a plant
    assert got[0]["objects"][0]["position"][0] == pytest.approx(1.0, abs=0.05)
    log = proc.log()
    assert "not finite or beyond 100000 m of the origin" in log
    assert "class ids must be 0...255, got 259...259" in log
    assert proc.poll() is None
    node.destroy_node()
