"""The readiness handshake over DDS: a node announces itself on the latched osiris/ready once its
stage is loaded and every input is connected; bag_player waits for all the nodes it is told to."""

from __future__ import annotations

import pytest
from ros_harness import ros_params
from test_graph_nodes import make_executor, spin_until, wait_for_log

pytestmark = pytest.mark.timeout(180)


def test_node_announces_ready_once_its_inputs_are_connected(ros_context, spawn_node):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from osiris_ros.nodes.qos import history_qos, reliable_qos

    node = rclpy.create_node("test_ready_client", context=ros_context)
    ex = make_executor(ros_context, node)
    ready: list[str] = []
    node.create_subscription(String, "/osiris/ready", lambda m: ready.append(m.data), history_qos(100))
    proc = spawn_node("osiris_ros.nodes.clustering_node")
    wait_for_log(proc, "]: ready", 60)
    for _ in range(20):  # a second of spinning: nothing may come yet
        ex.spin_once(timeout_sec=0.05)
    assert "clustering_node" not in ready  # no publisher of its inputs yet: not ready
    node.create_publisher(PointCloud2, "/osiris/mesh/updated_vertices", reliable_qos())
    node.create_publisher(PoseStamped, "/osiris/keyframe/pose", reliable_qos())
    spin_until(ex, lambda: "clustering_node" in ready, 60, "clustering_node on /osiris/ready")
    assert "every input connected" in proc.log()
    node.destroy_node()


def test_bag_player_waits_for_every_announced_node(ros_context, spawn_node, real_data):
    import rclpy
    from std_msgs.msg import String

    from osiris_ros.nodes.qos import LATCHED_QOS

    node = rclpy.create_node("test_ready_announcer", context=ros_context)
    names = ["alpha_node", "beta_node", "gamma_node"]
    pubs = [node.create_publisher(String, "/osiris/ready", LATCHED_QOS) for _ in names]
    for pub, name in zip(pubs, names, strict=True):  # three nodes, each its own latched sample
        pub.publish(String(data=name))
    bag = real_data / "rosbag2_tests" / "mcap_talker"
    proc = spawn_node(
        "osiris_ros.nodes.bag_player",
        ros_params(bag=bag, rate="0.0", wait_for_subscribers="120.0", wait_for_nodes=names,
                   wait_topics="['/osiris/ready']"),
    )
    wait_for_log(proc, "; playing", 150)
    log = proc.log()
    assert "['alpha_node', 'beta_node', 'gamma_node'] ready; playing" in log, log
    assert "not ready" not in log
    node.destroy_node()
