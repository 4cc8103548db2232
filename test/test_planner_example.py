"""examples/planner_node.py: which row is plant X in, and the route there, on the known grid farm."""

from __future__ import annotations

import importlib.util
import json
import time
from pathlib import Path

import pytest
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String
from test_scene_graph import HEADLAND_X, grid_farm

from osiris_ros.graph import json_io
from osiris_ros.graph.reader import GraphReader
from osiris_ros.nodes.qos import LATCHED_QOS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "planner_node.py"


def _example():
    spec = importlib.util.spec_from_file_location("planner_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def farm_doc():
    farm = grid_farm()
    return farm, json_io.DocumentWriter(farm.graph).dumps(stamp_ns=1, frame="odom")


def test_answer_picks_the_row_and_the_shortest_route(farm_doc):
    farm, text = farm_doc
    reader, planner = GraphReader.from_text(text), _example()
    # plant 115: x = 5 on the line y = 2, shared by rows 1 and 3; from inside row 3 the way is row 3
    got = planner.answer(reader, "115", (8.2, 3.1))
    r1, r3 = farm.rows[1.0], farm.rows[3.0]
    assert got["line"] == farm.lines[2.0] and got["rows"] == sorted([r1, r3]) and got["row"] == r3
    assert got["route"] == farm.lane_paths[r3][8:4:-1] and got["length_m"] == pytest.approx(3.0)
    assert got["waypoints"][-1] == reader.position(reader.find("plants", 115))
    assert got["section"] == farm.sections["berry"]
    assert planner.answer(reader, "id:999999", (0, 0))["error"].startswith("no such plant")


def test_planner_node_answers_over_dds(farm_doc, ros_context, spawn_node):
    farm, text = farm_doc
    import rclpy

    node = rclpy.create_node("planner_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    answers, routes = [], []
    graph_pub = node.create_publisher(String, "osiris/scene_graph", LATCHED_QOS)
    odom_pub = node.create_publisher(Odometry, "osiris/odometry", 10)
    node.create_subscription(String, "planner/answer", lambda m: answers.append(json.loads(m.data)),
                             LATCHED_QOS)
    node.create_subscription(PathMsg, "planner/route", routes.append, LATCHED_QOS)
    graph_pub.publish(String(data=text))
    proc = spawn_node("examples.planner_node", ["--ros-args", "-p", "plant:=145"])
    odom = Odometry()
    odom.pose.pose.position.x, odom.pose.pose.position.y = -3.0, 0.5
    end = time.monotonic() + 60

    def answered() -> bool:  # the answer from "here", and the route published with it
        return bool(answers and routes) and answers[-1].get("length_m") == 16.5 \
            and len(routes[-1].poses) == len(answers[-1]["route"]) + 1

    while time.monotonic() < end and not answered():
        odom_pub.publish(odom)
        executor.spin_once(timeout_sec=0.2)
        assert proc.poll() is None, proc.log()
    r11 = farm.rows[11.0]
    got = answers[-1]
    # down the headland from y = 1 to y = 11 (10 m), into row 11 (1.5 m), along it to x = 5 (5 m)
    assert got["row"] == r11 and got["section"] == farm.sections["grape"], got
    assert got["length_m"] == pytest.approx(10.0 + abs(HEADLAND_X) + 5.0)
    assert got["route"][-6:] == farm.lane_paths[r11][:6]
    path = routes[-1]
    assert path.header.frame_id == "odom" and len(path.poses) == len(got["route"]) + 1
    last = path.poses[-1].pose.position
    assert (last.x, last.y) == (5.0, 12.0)
    node.destroy_node()
