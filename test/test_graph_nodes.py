"""clustering_node and scene_graph_node in their own processes, over real DDS (loopback)."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest
from ros_harness import ros_params

from osiris_ros.graph import json_io
from osiris_ros.graph.scene_graph import Layer
from osiris_ros.objects import messages
from osiris_ros.objects.clustering import ObjectSegmenter

pytestmark = pytest.mark.timeout(120)

PLANT, SOIL = 3, 1


def sphere(center, radius=0.3, n=400, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return np.asarray(center, float) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def spin_until(executor, predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


def wait_for_log(proc, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in proc.log():
        if proc.poll() is not None:
            raise AssertionError(f"node exited ({proc.returncode}) before logging {text!r}:\n{proc.log()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"node did not log {text!r} within {timeout} s:\n{proc.log()}")
        time.sleep(0.1)


def make_executor(ros_context, node):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    return ex


@pytest.mark.parametrize("executor", ["events", "single"])
def test_clustering_node_publishes_objects_and_survives_bad_clouds(ros_context, spawn_node, executor):
    import rclpy
    from sensor_msgs.msg import PointCloud2, PointField
    from std_msgs.msg import String

    from msg_adapters.clouds import array_to_pointcloud2
    from msg_adapters.stamps import make_header
    from osiris_ros.nodes.qos import history_qos, reliable_qos

    proc = spawn_node("osiris_ros.nodes.clustering_node", ["--ros-args", "-p", "cluster_tolerance:=0.22"],
                      env={"OSIRIS_EXECUTOR": executor})
    node = rclpy.create_node("test_clustering_client", context=ros_context)
    ex = make_executor(ros_context, node)
    got: list[str] = []
    node.create_subscription(String, "/osiris/objects", lambda m: got.append(m.data), history_qos())
    pub = node.create_publisher(PointCloud2, "/osiris/mesh/updated_vertices", reliable_qos())
    spin_until(
        ex,
        lambda: pub.get_subscription_count() > 0 and node.count_publishers("/osiris/objects") > 0,
        30,
        "clustering_node to connect",
    )

    bushes = [sphere((x, 0.0, 0.6), seed=i) for i, x in enumerate((0.0, 1.2, 2.4))]
    soil = np.stack(np.meshgrid(np.arange(-0.5, 3.0, 0.1), np.arange(-0.5, 0.5, 0.1)), -1).reshape(-1, 2)
    soil = np.concatenate([soil, np.full((len(soil), 1), 0.2)], axis=1)
    pts = np.concatenate([*bushes, soil])
    cloud = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u1"), ("id", "u4")])
    cloud["x"], cloud["y"], cloud["z"] = pts.T
    cloud["label"] = [PLANT] * 1200 + [SOIL] * len(soil)
    cloud["id"] = np.arange(len(pts)) + 1000
    header = make_header(5_000_000_123, "odom")

    bad = array_to_pointcloud2(cloud[["x", "y", "z", "id"]], header)  # no label field
    pub.publish(bad)
    garbage = PointCloud2(header=header, height=1, width=10, point_step=16, row_step=160)
    garbage.fields = [PointField(name="x", offset=0, datatype=7, count=1)]
    garbage.data = b"\x00" * 20  # far fewer bytes than width * point_step
    pub.publish(garbage)
    pub.publish(array_to_pointcloud2(cloud, header))
    spin_until(ex, lambda: got, 30, "/osiris/objects")

    doc = json.loads(got[0])
    assert len(got) == 1  # the two bad clouds were skipped, not answered
    assert doc["schema"] == "osiris_objects/1" and doc["stamp"] == {"sec": 5, "nanosec": 123}
    assert doc["frame_id"] == "odom" and doc["removed"] == [] and doc["merged"] == []
    objs = sorted(doc["objects"], key=lambda o: o["centroid"][0])
    assert sorted(o["id"] for o in objs) == [0, 1, 2]
    for k, o in enumerate(objs):
        assert o["label"] == PLANT and o["label_name"] == "plant" and o["num_vertices"] == 400
        assert o["vertex_ids"] == list(range(1000 + 400 * k, 1400 + 400 * k))
        np.testing.assert_allclose(o["centroid"], bushes[k].astype(np.float32).mean(axis=0), atol=1e-5)
        box_min = bushes[k].astype(np.float32).min(axis=0)
        box_min[2] = 0.2  # the box reaches down to the soil the bush stands on
        np.testing.assert_allclose(o["bbox_min"], box_min, atol=1e-6)
        assert o["anchor_vertex"]["id"] in o["vertex_ids"]
    log = proc.log()
    assert "lacks fields ['label']" in log and "inconsistent" in log
    assert proc.poll() is None
    node.destroy_node()


def farm_objects_json(stamp_ns: int) -> str:
    """/osiris/objects of 3 planting lines 3 m apart, 6 bushes each, from the real clustering core."""
    parts = [sphere((1.2 * i, 3.0 * li, 0.6), seed=10 * li + i) for li in range(3) for i in range(6)]
    pts = np.concatenate(parts)
    update = ObjectSegmenter().process(pts, np.full(len(pts), PLANT), np.arange(len(pts)), stamp_ns)
    return messages.to_json(messages.from_update(update, stamp_ns))


def start_scene_graph_node(ros_context, spawn_node, tmp_path, client: str):
    """scene_graph_node saving to ``tmp_path``/graph.json (no join wait) and a client node ``client``
    with its executor and an /osiris/objects publisher: (save path, process, node, executor, publisher)."""
    import rclpy
    from std_msgs.msg import String

    from osiris_ros.nodes.qos import history_qos

    save = tmp_path / "graph.json"
    proc = spawn_node("osiris_ros.nodes.scene_graph_node", ros_params(join_timeout="0.0", save_path=save))
    node = rclpy.create_node(client, context=ros_context)
    ex = make_executor(ros_context, node)
    return save, proc, node, ex, node.create_publisher(String, "/osiris/objects", history_qos())


def test_scene_graph_node_serves_late_joiners_saves_and_survives_bad_json(ros_context, spawn_node, tmp_path):
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import MarkerArray

    from osiris_ros.nodes.qos import LATCHED_QOS, history_qos

    save, proc, node, ex, pub = start_scene_graph_node(ros_context, spawn_node, tmp_path, "test_graph_client")
    places = node.create_publisher(String, "/osiris/places", history_qos())
    spin_until(
        ex,
        lambda: pub.get_subscription_count() > 0 and places.get_subscription_count() > 0,
        30,
        "scene_graph_node to subscribe",
    )
    good = farm_objects_json(7_000_000_000)
    doc = json.loads(good)
    places.publish(String(data=json.dumps({"nodes": []})))
    pub.publish(String(data="{not json"))
    pub.publish(String(data=json.dumps({**doc, "objects": [{"id": 1}]})))
    pub.publish(String(data=good))
    wait_for_log(proc, "18 plants, 3 lines, 2 rows, 1 sections", 60)

    # a subscriber created after the graph was published still receives it (latched)
    got: list[str] = []
    node.create_subscription(String, "/osiris/scene_graph", lambda m: got.append(m.data), LATCHED_QOS)
    spin_until(ex, lambda: got, 30, "the latched /osiris/scene_graph")
    graph = json_io.from_json(json.loads(got[-1]))
    counts = {layer: graph.num_nodes(layer) for layer in Layer}
    assert counts == {
        Layer.MESH: 18,
        Layer.PATHS: 0,
        Layer.PLANTS: 18,
        Layer.LINES: 3,
        Layer.ROWS: 2,
        Layer.SECTIONS: 1,
    }
    shared = [n for n in graph.nodes(Layer.LINES) if len(graph.parents(n.id, Layer.ROWS)) == 2]
    assert len(shared) == 1 and abs(shared[0].position[1] - 3.0) < 0.1
    assert sorted(len(graph.children(n.id, Layer.PLANTS)) for n in graph.nodes(Layer.LINES)) == [6, 6, 6]
    log = proc.log()
    assert "osiris/objects: skipped (InputError" in log and "not valid JSON" in log
    assert "objects[0]: missing fields" in log
    assert "osiris/places: skipped (InputError at validation.py" in log
    assert "/osiris/places: expected schema 'osiris_places/1'" in log
    markers = []
    node.create_subscription(MarkerArray, "/osiris/scene_graph/markers", markers.append, LATCHED_QOS)
    spin_until(ex, lambda: markers, 30, "the latched markers")
    by_ns = {m.ns: m for m in markers[-1].markers}
    assert len(by_ns["plants"].points) == 18 and len(by_ns["lines"].points) == 2 * 3
    assert len(by_ns["rows"].points) == 2 * 2

    client = node.create_client(Trigger, "/scene_graph_node/save")
    spin_until(ex, client.service_is_ready, 30, "the ~/save service")
    future = client.call_async(Trigger.Request())
    spin_until(ex, future.done, 30, "the ~/save response")
    assert future.result().success, future.result().message
    assert json_io.load(save) == graph
    save.unlink()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0
    assert json_io.load(save) == graph  # written again on shutdown
    # the three bad inputs are counted at shutdown, the line the launcher's summary reads
    from osiris_ros.launching import skipped_inputs

    assert skipped_inputs(proc.log_path.parent) == {"scene_graph_node": 3}, proc.log()[-600:]
    node.destroy_node()
