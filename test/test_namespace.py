"""Relative topic names: ``-r __ns:=/husky1`` moves every node's topics under ``/husky1``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rclpy
from rclpy.context import Context

from osiris_ros.nodes.composed import node_class

pytestmark = pytest.mark.timeout(120)

GLOBAL = {"/rosout", "/parameter_events", "/clock"}


@pytest.mark.parametrize(
    ("node", "overrides"),
    [
        ("keyframe_node", ["odometry_source:=topic"]),
        ("depth_node", []),
        ("mapping_node", []),
        ("clustering_node", []),
        ("scene_graph_node", []),
        ("bag_player", ["bag:=test/data/rosbag2_tests/mcap_talker", "lockstep:=false"]),
    ],
)
def test_every_topic_of_a_namespaced_node_is_in_its_namespace(node: str, overrides: list[str]) -> None:
    context = Context()
    args = ["--ros-args", "-r", "__ns:=/husky1", *(a for p in overrides for a in ("-p", p))]
    rclpy.init(args=["probe", *args], context=context)
    try:
        instance = node_class(node)(context=context)
        try:
            names = {p.topic_name for p in instance.publishers}
            names |= {s.topic_name for s in instance.subscriptions}
            outside = sorted(n for n in names - GLOBAL if not n.startswith("/husky1/"))
            assert not outside, f"{node} uses absolute topics: {outside}"
            assert len(names - GLOBAL) >= 2
        finally:
            instance.destroy_node()
    finally:
        context.try_shutdown()


def test_namespaced_clustering_node_over_dds(ros_context, spawn_node) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String
    from test_graph_nodes import sphere, spin_until

    from msg_adapters.clouds import array_to_pointcloud2
    from msg_adapters.stamps import make_header
    from osiris_ros.nodes.qos import reliable_qos

    spawn_node("osiris_ros.nodes.clustering_node", ["--ros-args", "-r", "__ns:=/husky1"])
    node = rclpy.create_node("test_namespace_client", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    got: dict[str, list[str]] = {"/husky1/osiris/objects": [], "/osiris/objects": []}
    for topic, out in got.items():
        node.create_subscription(String, topic, lambda m, out=out: out.append(m.data), reliable_qos())
    pub = node.create_publisher(PointCloud2, "/husky1/osiris/mesh/updated_vertices", reliable_qos())
    spin_until(ex, lambda: pub.get_subscription_count() > 0, 30, "namespaced clustering_node")
    pts = sphere((1.0, 0.0, 0.6))
    cloud = np.zeros(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("label", "u1"), ("id", "u4")])
    cloud["x"], cloud["y"], cloud["z"] = pts.T
    cloud["label"], cloud["id"] = 3, np.arange(len(pts))
    pub.publish(array_to_pointcloud2(cloud, make_header(1_000_000_000, "odom")))
    spin_until(ex, lambda: got["/husky1/osiris/objects"], 30, "/husky1/osiris/objects")
    assert len(json.loads(got["/husky1/osiris/objects"][0])["objects"]) == 1
    assert node.count_publishers("/osiris/objects") == 0 and not got["/osiris/objects"]
    node.destroy_node()


@pytest.mark.parametrize(
    ("node", "topic"), [("mapping_node", "/osiris/places"), ("clustering_node", "/osiris/objects")]
)
def test_places_and_objects_keep_a_history_for_a_restarted_scene_graph(node: str, topic: str) -> None:
    """scene_graph_node subscribes TRANSIENT_LOCAL: a volatile publisher would never reach it."""
    from rclpy.qos import DurabilityPolicy

    context = Context()
    rclpy.init(args=["probe"], context=context)
    try:
        instance = node_class(node)(context=context)
        try:
            pub = next(p for p in instance.publishers if p.topic_name == topic)
            assert pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            assert pub.qos_profile.depth >= 100
        finally:
            instance.destroy_node()
    finally:
        context.try_shutdown()
