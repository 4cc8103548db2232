"""Stamps repeated or going backwards, and SIGINT while publishing (real nodes over DDS).

Before: two stereo pairs with one stamp gave two odometry messages with different poses for that
stamp, and an older pair was accepted; a SIGINT arriving while scene_graph_node published made it
exit 1 ("publisher's context is invalid").
"""

from __future__ import annotations

import signal

import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)
from test_graph_nodes import farm_objects_json, spin_until, start_scene_graph_node
from test_keyframe_node import Harness, read_frames

from msg_adapters import stamp_to_ns

pytestmark = pytest.mark.timeout(180)


def test_keyframe_node_refuses_repeated_and_backward_stamps(small_farm, spawn_node, ros_context):  # noqa: F811
    frames, linfo, rinfo = read_frames(small_farm.bag, 4)
    proc = spawn_node("osiris_ros.nodes.keyframe_node", ["--ros-args", "-p", "reliable_sensors:=true"])
    h = Harness(ros_context)
    try:
        assert h.wait_connected(), proc.log()
        (s0, f0), (s1, f1), (s2, f2), _ = frames
        h.publish_infos(linfo, rinfo, s0)
        for stamp, f in ((s0, f0), (s1, f1)):
            h.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
        assert h.spin_until(lambda: len(h.odom) == 2, 20.0), proc.log()
        h.publish_pair(s1, f2["left"][..., :3].copy(), f2["right"][..., :3].copy())  # stamp repeated
        h.publish_pair(s0, f2["left"][..., :3].copy(), f2["right"][..., :3].copy())  # going backwards
        h.publish_pair(s2, f2["left"][..., :3].copy(), f2["right"][..., :3].copy())
        assert h.spin_until(lambda: len(h.odom) == 3, 20.0), proc.log()
        h.spin_until(lambda: False, 0.5)
        assert [stamp_to_ns(o.header.stamp) for o in h.odom] == [s0, s1, s2]  # one odometry per stamp
        assert "stamp repeated or going backwards" in proc.log()
        assert proc.poll() is None
    finally:
        h.close()


def test_sigint_while_publishing_exits_cleanly(ros_context, spawn_node, tmp_path):
    from std_msgs.msg import String

    from osiris_ros.graph import json_io
    from osiris_ros.nodes.qos import LATCHED_QOS

    save, proc, node, ex, pub = start_scene_graph_node(ros_context, spawn_node, tmp_path, "test_sigint")
    graphs: list[str] = []
    node.create_subscription(String, "/osiris/scene_graph", lambda m: graphs.append(m.data), LATCHED_QOS)
    spin_until(ex, lambda: pub.get_subscription_count() > 0, 30, "scene_graph_node")
    for k in range(40):  # a stream of updates: the node is publishing when the signal comes
        pub.publish(String(data=farm_objects_json((k + 1) * 1_000_000_000)))
    spin_until(ex, lambda: len(graphs) >= 2, 60, "the node publishing graphs")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 0, proc.log()
    assert "Traceback" not in proc.log() and "run-time error" not in proc.log()
    assert json_io.load(save).num_nodes() > 0  # and it saved what it had
    node.destroy_node()
