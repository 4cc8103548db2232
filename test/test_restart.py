"""SIGKILL of scene_graph_node mid-run and a restart lose no plant (real nodes over DDS).

clustering_node turns a short synthetic stream of mesh-vertex clouds (three new bushes per keyframe)
into plant objects; scene_graph_node folds them into the graph and saves it after every keyframe.
Run A goes through undisturbed. Run B kills scene_graph_node (SIGKILL) after keyframe 3, keeps
feeding keyframes 4 and 5 while it is down, restarts it on the same save_path and finishes: the
restarted node reloads the saved graph and catches up on the objects it missed (their topic keeps
a TRANSIENT_LOCAL history). Before: 23 of 32 plants held at the kill never came back.
"""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest
from test_graph_nodes import make_executor, sphere, spin_until

from osiris_ros.graph import json_io
from osiris_ros.graph.scene_graph import Layer

pytestmark = pytest.mark.timeout(300)
S = 1_000_000_000
KEYFRAMES = 8
KILL_AFTER, DOWN = 3, (4, 5)


def cloud_msg(k: int):
    from msg_adapters.clouds import array_to_pointcloud2
    from msg_adapters.stamps import make_header

    bushes = [sphere((1.2 * (3 * k + i), 0.0, 0.6), seed=3 * k + i) for i in range(3)]
    pts = np.concatenate(bushes)
    c = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u1"), ("id", "u4")])
    c["x"], c["y"], c["z"] = pts.T
    c["label"], c["id"] = 3, np.arange(len(pts)) + 10_000 * k
    return array_to_pointcloud2(c, make_header((k + 1) * S, "odom"))


class Driver:
    def __init__(self, ros_context, name: str) -> None:
        import rclpy
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from osiris_ros.nodes.qos import LATCHED_QOS, history_qos, reliable_qos

        self.node = rclpy.create_node(name, context=ros_context)
        self.ex = make_executor(ros_context, self.node)
        self.objects: list[int] = []
        self.graph_stamp: int | None = None
        self.pub = self.node.create_publisher(PointCloud2, "/osiris/mesh/updated_vertices", reliable_qos(50))
        self.node.create_subscription(
            String, "/osiris/objects", lambda m: self.objects.append(json.loads(m.data)["stamp"]["sec"]),
            history_qos(),
        )
        self.node.create_subscription(String, "/osiris/scene_graph", self._on_graph, LATCHED_QOS)

    def _on_graph(self, msg) -> None:
        self.graph_stamp = json.loads(msg.data)["metadata"]["stamp_ns"]

    def keyframe(self, k: int, graph_up: bool = True) -> None:
        spin_until(self.ex, lambda: self.pub.get_subscription_count() > 0, 30, "clustering_node")
        for attempt in range(3):  # a cloud sent before clustering_node matched us is lost: send again
            self.pub.publish(cloud_msg(k))
            try:
                spin_until(self.ex, lambda: k + 1 in self.objects, 20, f"the objects of keyframe {k}")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        if graph_up:
            spin_until(self.ex, lambda: self.graph_stamp == (k + 1) * S, 60, f"the graph of keyframe {k}")

    def close(self) -> None:
        self.node.destroy_node()


def start_graph(spawn_node, save):
    return spawn_node("osiris_ros.nodes.scene_graph_node",
                      ["--ros-args", "-p", "join_timeout:=0.0", "-p", f"save_path:={save}"])


def plants(path) -> set[int]:
    return {int(n.name) for n in json_io.load(path).nodes(Layer.PLANTS)}


def test_sigkill_and_restart_keep_every_plant(ros_context, spawn_node, tmp_path):
    # run A: undisturbed
    save_a = tmp_path / "a.json"
    clustering = spawn_node("osiris_ros.nodes.clustering_node")
    graph = start_graph(spawn_node, save_a)
    d = Driver(ros_context, "test_restart_a")
    for k in range(KEYFRAMES):
        d.keyframe(k)
    for proc in (graph, clustering):
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, proc.log()
    d.close()
    plants_a = plants(save_a)
    assert len(plants_a) == 3 * KEYFRAMES

    # run B: SIGKILL after keyframe KILL_AFTER, keyframes DOWN while it is down, restart, finish
    save_b = tmp_path / "b.json"
    clustering = spawn_node("osiris_ros.nodes.clustering_node")
    graph = start_graph(spawn_node, save_b)
    d = Driver(ros_context, "test_restart_b")
    for k in range(KILL_AFTER + 1):
        d.keyframe(k)
    spin_until(d.ex, lambda: json.loads(save_b.read_text())["metadata"]["stamp_ns"] == (KILL_AFTER + 1) * S,
               30, "the save of the last keyframe before the kill")
    saved_before_kill = plants(save_b)
    graph.send_signal(signal.SIGKILL)
    graph.wait(timeout=30)
    for k in DOWN:
        d.keyframe(k, graph_up=False)
    d.graph_stamp = None
    graph = start_graph(spawn_node, save_b)
    spin_until(d.ex, lambda: d.graph_stamp == (DOWN[-1] + 1) * S, 60, "the restarted node to catch up")
    for k in range(DOWN[-1] + 1, KEYFRAMES):
        d.keyframe(k)
    graph.send_signal(signal.SIGINT)
    assert graph.wait(timeout=30) == 0
    assert "reloaded" in graph.log() and "skipped" in graph.log()  # history before the save: skipped
    plants_b = plants(save_b)
    print(f"SIGKILL figures: {len(saved_before_kill)} plants saved before the kill, "
          f"{len(plants_b)} at the end with the kill, {len(plants_a)} without")
    assert len(saved_before_kill) == 3 * (KILL_AFTER + 1)
    assert saved_before_kill <= plants_b
    assert plants_b == plants_a  # as many plants (the same ones) as the run without the kill
    d.close()
