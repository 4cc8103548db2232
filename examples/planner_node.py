#!/usr/bin/env python3
"""The pattern for planners: which row is plant X in, and how do I get there from here?

A plain rclpy node (copy it, with ``osiris_ros/graph/reader.py``) that subscribes to the latched scene
graph and to the odometry, and answers each time either changes:

Subscribes
  ``osiris/scene_graph`` (std_msgs/String, ``osiris_scene_graph/1`` JSON; RELIABLE + TRANSIENT_LOCAL)
  ``osiris/odometry`` (nav_msgs/Odometry): where "here" is.
Publishes
  ``planner/route`` (nav_msgs/Path, frame of the graph): from the path node nearest the robot over the
  paths layer to the path node of the plant's row nearest the plant, then the plant itself;
  ``planner/answer`` (std_msgs/String, JSON): plant, line, rows, section, route node ids, length.
Parameters
  ``plant`` (string): the plant's name in the graph (e.g. its survey id), or ``id:N`` for node id N.

    python examples/planner_node.py --ros-args -p plant:=17
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from osiris_ros.graph.reader import GraphReader  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)  # as scene_graph_node publishes


def find_plant(reader: GraphReader, key: str) -> int | None:
    """``id:N`` -> node N; else the plant named ``key`` (as a number if it reads as one)."""
    if key.startswith("id:"):
        node = int(key[3:])
        return node if node in reader.ids("plants") else None
    for name in ((int(key), key) if key.lstrip("-").isdigit() else (key,)):
        found = reader.find("plants", name)
        if found is not None:
            return found
    return None


def answer(reader: GraphReader, key: str, here: tuple[float, float]) -> dict:
    """Where plant ``key`` is in the hierarchy, and the route to it from ``here`` (x, y)."""
    import networkx as nx

    plant = find_plant(reader, key)
    if plant is None:
        return {"plant": key, "error": "no such plant in the graph (yet)"}
    rows = sorted(reader.rows_of_plant(plant))
    out = {"plant": key, "node": plant, "position": reader.position(plant),
           "line": reader.line_of_plant(plant), "rows": rows,
           "section": reader.section_of_row(rows[0]) if rows else None}
    if not rows:
        out["error"] = "the plant is on no row yet (its line has no neighbour line)"
        return out
    if not reader.ids("paths"):
        out["error"] = "the graph has no paths layer yet"
        return out
    graph = nx.Graph()
    graph.add_nodes_from(reader.ids("paths"))
    graph.add_weighted_edges_from((a, b, math.dist(reader.position(a), reader.position(b)))
                                  for a, b in reader.path_edges())
    start = reader.nearest_path_node(here)
    target_xy = reader.position(plant)[:2]
    best = None
    for row in rows:  # the row from which the plant is nearest by route
        lane = reader.paths_of_row(row) or None
        goal = reader.nearest_path_node(target_xy, lane)
        try:
            length, route = nx.single_source_dijkstra(graph, start, goal)
        except nx.NetworkXNoPath:
            continue
        if best is None or length < best[0]:
            best = (length, route, row)
    if best is None:
        out["error"] = f"no route over the paths layer from path node {start} to rows {rows}"
        return out
    length, route, row = best
    out.update(row=row, route=route, length_m=round(length, 3),
               waypoints=[reader.position(n) for n in route] + [reader.position(plant)])
    return out


class PlannerExample(Node):
    def __init__(self) -> None:
        super().__init__("planner_example")
        # a survey id reads as an integer on the command line: accept any type, compare as text
        self.key = str(self.declare_parameter("plant", "", ParameterDescriptor(dynamic_typing=True)).value)
        self.reader: GraphReader | None = None
        self.here = (0.0, 0.0)
        self.route_pub = self.create_publisher(PathMsg, "planner/route", LATCHED)
        self.answer_pub = self.create_publisher(String, "planner/answer", LATCHED)
        self.create_subscription(String, "osiris/scene_graph", self.on_graph, LATCHED)
        self.create_subscription(Odometry, "osiris/odometry", self.on_odometry, 10)

    def on_graph(self, msg: String) -> None:
        try:
            self.reader = GraphReader.from_text(msg.data)
        except ValueError as err:
            self.get_logger().error(f"osiris/scene_graph: {err}")
            return
        self.reply()

    def on_odometry(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        moved = math.dist(self.here, (p.x, p.y)) > 0.5
        self.here = (p.x, p.y)
        if moved:
            self.reply()

    def reply(self) -> None:
        if self.reader is None or not self.key:
            return
        result = answer(self.reader, self.key, self.here)
        self.answer_pub.publish(String(data=json.dumps(result)))
        if "error" in result:
            self.get_logger().warning(f"plant {self.key}: {result['error']}")
            return
        frame = self.reader.metadata.get("frame", "odom")
        path = PathMsg()
        path.header.frame_id = frame
        for x, y, z in result["waypoints"]:
            pose = PoseStamped()
            pose.header.frame_id = frame
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        self.route_pub.publish(path)
        self.get_logger().info(f"plant {self.key}: line {result['line']}, row {result['row']}, section "
                               f"{result['section']}; route {result['length_m']} m over "
                               f"{len(result['route'])} path nodes")


def main() -> None:
    rclpy.init()
    node = PlannerExample()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
