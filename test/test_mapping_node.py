"""mapping_node in its own process over real DDS: keyframes in, labelled mesh vertices, mesh marker,
places out; the mesh saved on request and at shutdown; bad keyframes skipped."""

from __future__ import annotations

import signal
import time

import numpy as np
import open3d as o3d
import pytest
from test_graph_nodes import make_executor, spin_until, wait_for_log
from test_mapping_tsdf import PLANT, K, camera_pose, render, true_distance

from msg_adapters.camera_info import CameraModel, model_to_camera_info
from msg_adapters.clouds import pointcloud2_to_array
from msg_adapters.images import numpy_to_image
from msg_adapters.poses import matrix_to_pose_stamped
from msg_adapters.stamps import make_header
from osiris_ros.mapping.places_msg import places_from_json

pytestmark = pytest.mark.timeout(180)


def test_mapping_node_maps_keyframes_and_saves_the_mesh(ros_context, spawn_node, tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker

    from osiris_ros.nodes.qos import reliable_qos

    ply = tmp_path / "mesh.ply"
    proc = spawn_node("osiris_ros.nodes.mapping_node",
                      ["--ros-args", "-p", f"mesh_save_path:={ply}", "-p", "tsdf.max_depth:=6.0",
                       "-p", "mesh_every:=1"])
    node = rclpy.create_node("test_mapping_client", context=ros_context)
    ex = make_executor(ros_context, node)
    q = reliable_qos()
    clouds, places, markers = [], [], []
    node.create_subscription(PointCloud2, "/osiris/mesh/updated_vertices", clouds.append, q)
    node.create_subscription(String, "/osiris/places", lambda m: places.append(places_from_json(m.data)), q)
    node.create_subscription(Marker, "/osiris/mesh", markers.append, q)
    pubs = {
        "depth": node.create_publisher(Image, "/osiris/keyframe/depth", q),
        "semantics": node.create_publisher(Image, "/osiris/keyframe/semantics", q),
        "pose": node.create_publisher(PoseStamped, "/osiris/keyframe/pose", q),
        "info": node.create_publisher(CameraInfo, "/osiris/keyframe/left/camera_info", q),
    }
    spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
               and node.count_publishers("/osiris/places") > 0, 30, "mapping_node to connect")
    info = model_to_camera_info(CameraModel(160, 120, K, np.hstack([K, np.zeros((3, 1))])))

    def send(k: int, x: float, bad: bool = False) -> None:
        stamp = k * 100_000_000 + 7
        depth, labels = render(camera_pose(x))
        if bad:
            labels = labels[:, :-8]
        header = make_header(stamp, "zed_left_camera_optical_frame")
        pubs["info"].publish(info)
        pubs["depth"].publish(numpy_to_image(depth, "32FC1", header))
        pubs["semantics"].publish(numpy_to_image(np.ascontiguousarray(labels), "mono8", header))
        pubs["pose"].publish(matrix_to_pose_stamped(camera_pose(x), stamp, "odom"))

    spin_until(ex, lambda: node.count_subscribers("/osiris/keyframe/left/camera_info") > 0, 10, "info sub")
    pubs["info"].publish(info)
    time.sleep(0.5)
    for k, x in enumerate(np.linspace(0.0, 1.2, 4)):
        send(k + 1, x)
        spin_until(ex, lambda k=k: len(places) > k, 60, f"keyframe {k + 1} output")
    assert len(clouds) == 4 and [p.stamp_ns for p in places] == [k * 100_000_000 + 7 for k in range(1, 5)]
    assert clouds[-1].header.stamp.sec == 0 and clouds[-1].header.stamp.nanosec == 400_000_007
    cloud = np.concatenate([pointcloud2_to_array(c) for c in clouds])
    assert set(cloud.dtype.names) >= {"x", "y", "z", "label", "id"}
    pts = np.stack([cloud[a] for a in "xyz"], axis=1).astype(np.float64)
    live = cloud["label"] != 0
    assert np.median(true_distance(pts[live])) < 0.05
    plant = pts[cloud["label"] == PLANT]
    assert len(plant) > 100 and np.all(np.abs(np.linalg.norm(plant - [3.0, 0.0, 0.5], axis=1) - 0.5) < 0.15)
    assert markers and markers[-1].type == Marker.TRIANGLE_LIST and len(markers[-1].points) % 3 == 0
    assert len(markers[-1].colors) == len(markers[-1].points)

    # a bad keyframe (semantics of another size) is logged and skipped; the node goes on
    send(9, 1.3, bad=True)
    wait_for_log(proc, "expected the CameraInfo", 30)
    send(10, 1.4)
    spin_until(ex, lambda: len(places) == 5, 60, "the keyframe after the bad one")

    client = node.create_client(Trigger, "/mapping_node/save_mesh")
    spin_until(ex, client.service_is_ready, 30, "the save_mesh service")
    future = client.call_async(Trigger.Request())
    spin_until(ex, future.done, 60, "the save_mesh reply")
    assert future.result().success and ply.is_file()
    saved = o3d.io.read_triangle_mesh(str(ply))
    assert len(saved.triangles) > 500
    ply.unlink()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=30)
    assert proc.returncode == 0 and ply.is_file(), proc.log()
