"""Every topic of the pipeline by its stream name, relative so that a namespace moves the pipeline.

One naming scheme for topic parameters across nodes: a node's topics are its ``topics.<stream>``
parameters (the fields of its ``*Topics`` config), and a stream has the same parameter name in the
node that publishes it and in every node that subscribes to it (``topics.keyframe_depth`` in
depth_node and mapping_node). Names are relative: ``-r __ns:=/husky1`` puts a whole pipeline, bag
player included, under ``/husky1`` (``/clock`` stays global). A node's private services use ``~/``.
"""

from __future__ import annotations

from typing import Any

from osiris_ros.settings import setting

ZED = "zed/zed_node"

DEFAULTS = {
    # the stereo camera (ZED ROS 2 wrapper names)
    "left_image": f"{ZED}/left/image_rect_color",
    "right_image": f"{ZED}/right/image_rect_color",
    "left_camera_info": f"{ZED}/left/camera_info",
    "right_camera_info": f"{ZED}/right/camera_info",
    "external_odometry": f"{ZED}/odom",
    "imu": f"{ZED}/imu/data",
    # a simulator's truth (ground_truth perception backends)
    "ground_truth_odometry": "ground_truth/odom",
    # keyframe_node
    "odometry": "osiris/odometry",
    "keyframe_left_image": "osiris/keyframe/left/image_rect",
    "keyframe_right_image": "osiris/keyframe/right/image_rect",
    "keyframe_left_camera_info": "osiris/keyframe/left/camera_info",
    "keyframe_right_camera_info": "osiris/keyframe/right/camera_info",
    "keyframe_pose": "osiris/keyframe/pose",
    # perception
    "keyframe_depth": "osiris/keyframe/depth",
    "keyframe_depth_confidence": "osiris/keyframe/depth/confidence",
    "keyframe_semantics": "osiris/keyframe/semantics",
    # mapping, objects, graph
    "mesh_vertices": "osiris/mesh/updated_vertices",
    "mesh": "osiris/mesh",
    "places": "osiris/places",
    "objects": "osiris/objects",
    "scene_graph": "osiris/scene_graph",
    "scene_graph_markers": "osiris/scene_graph/markers",
    "scene_graph_updated": "osiris/scene_graph/updated",
    # coordination
    "ready": "osiris/ready",
    "bag_done": "bag_player/done",
}


def topic(stream: str, what: str) -> Any:
    """The ``setting`` of the topic parameter of ``stream`` (its default name, a description)."""
    return setting(DEFAULTS[stream], f"topic: {what}")
