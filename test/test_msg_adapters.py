"""msg_adapters on the real Spot bags (ROS 1, and converted to ROS 2) and through real rclpy messages."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.convert import convert
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from msg_adapters import (
    CameraModel,
    ImageEncodingError,
    ImuMessageError,
    UnsupportedCompressionError,
    array_to_pointcloud2,
    bgr_to_rgb,
    camera_info_to_model,
    compressed_to_numpy,
    depth_as_metres,
    image_to_numpy,
    imu_to_numpy,
    matrix_to_odometry,
    matrix_to_pose,
    matrix_to_pose_stamped,
    matrix_to_transform_stamped,
    model_to_camera_info,
    ns_to_stamp,
    numpy_to_compressed,
    numpy_to_image,
    odometry_to_matrix,
    pack_rgb,
    pointcloud2_to_array,
    pose_stamped_to_matrix,
    pose_to_matrix,
    stamp_to_ns,
    stereo_baseline,
    transform_stamped_to_matrix,
    unpack_rgb,
)
from msg_adapters.markers import (
    delete_all_marker,
    line_list_marker,
    marker_array,
    mesh_marker,
    mesh_marker_cdr,
    sphere_list_marker,
    text_marker,
)

SPOT = "ros1_spot_multi_image_ctu"
DEPTH, HAND_MONO, FRONT, HAND_COLOR = (
    "/spot/depth/frontleft/image",
    "/spot/camera/hand_mono/image",
    "/spot/camera/frontleft/image",
    "/spot/camera/hand_color/image",
)
JAZZY = get_typestore(Stores.ROS2_JAZZY)


def read_bag(path: Path) -> dict[str, object]:
    """topic -> the (single) rosbags-deserialised message of each topic."""
    with AnyReader([path], default_typestore=JAZZY) as reader:
        return {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}


@pytest.fixture(scope="module")
def raw(real_data: Path) -> dict[str, object]:
    return read_bag(real_data / SPOT / "raw.bag")


@pytest.fixture(scope="module")
def raw_arrays(raw: dict[str, object]) -> dict[str, np.ndarray]:
    return {topic: image_to_numpy(msg) for topic, msg in raw.items()}


# -- sensor_msgs/Image on the real ROS 1 bag --------------------------------------------------
def test_raw_bag_encodings_shapes_and_depth_statistics(raw, raw_arrays):
    assert {t: raw[t].encoding for t in raw} == {
        DEPTH: "16UC1",
        HAND_MONO: "mono8",
        FRONT: "mono8",
        HAND_COLOR: "rgb8",
    }
    depth = raw_arrays[DEPTH]
    assert depth.shape == (240, 424) and depth.dtype == np.uint16
    valid = int(np.count_nonzero(depth))
    assert valid == 65429 and valid / depth.size == pytest.approx(0.64297, abs=1e-5)
    assert int(depth.max()) == 4820
    assert raw_arrays[HAND_MONO].shape == (171, 224) and raw_arrays[HAND_MONO].dtype == np.uint8
    assert raw_arrays[FRONT].shape == (480, 640)
    color = raw_arrays[HAND_COLOR]
    assert color.shape == (480, 640, 3) and color.dtype == np.uint8
    assert raw[HAND_COLOR].is_bigendian == 1  # the real quirk: irrelevant for 8-bit data
    message_rgb = np.frombuffer(raw[HAND_COLOR].data, np.uint8).reshape(480, 640, 3)
    np.testing.assert_array_equal(bgr_to_rgb(color), message_rgb)


def test_depth_as_metres_marks_invalid_pixels_nan(raw_arrays):
    depth = raw_arrays[DEPTH]
    metres = depth_as_metres(depth)
    assert metres.dtype == np.float32
    assert int(np.isnan(metres).sum()) == int((depth == 0).sum())
    assert float(np.nanmax(metres)) == pytest.approx(4.820, abs=1e-6)
    float_depth = np.array([[0.0, np.nan, np.inf, 1.5]], np.float32)
    np.testing.assert_array_equal(np.isnan(depth_as_metres(float_depth)), [[True, True, True, False]])


# -- sensor_msgs/CompressedImage --------------------------------------------------------------
def test_compressed_bag_decodes_like_raw(real_data, raw_arrays):
    msgs = read_bag(real_data / SPOT / "compressed.bag")
    formats = {t.removesuffix("/compressed"): m.format for t, m in msgs.items()}
    assert formats == {
        DEPTH: "16UC1; png compressed ",
        HAND_MONO: "mono8; jpeg compressed ",
        FRONT: "mono8; jpeg compressed ",
        HAND_COLOR: "rgb8; jpeg compressed bgr8",
    }
    decoded = {t.removesuffix("/compressed"): compressed_to_numpy(m, t) for t, m in msgs.items()}
    np.testing.assert_array_equal(decoded[DEPTH], raw_arrays[DEPTH])  # PNG is lossless
    for topic in (HAND_MONO, FRONT):  # JPEG: the same picture up to compression noise
        assert decoded[topic].shape == raw_arrays[topic].shape
        assert _correlation(decoded[topic], raw_arrays[topic]) > 0.995, topic
    color, reference = decoded[HAND_COLOR], raw_arrays[HAND_COLOR]
    assert color.shape == reference.shape
    # same channel order (BGR): each channel matches its own, clearly better than blue vs red
    same = [_correlation(color[..., c], reference[..., c]) for c in range(3)]
    assert min(same) > 0.98
    assert _correlation(color[..., 0], reference[..., 2]) < min(same) - 0.05


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel().astype(float), b.ravel().astype(float))[0, 1])


def test_compressed_depth_bag_matches_raw_depth(real_data, raw_arrays):
    ((topic, msg),) = read_bag(real_data / SPOT / "compressedDepth.bag").items()
    assert msg.format == "16UC1; compressedDepth"
    depth = compressed_to_numpy(msg, topic)
    assert depth.shape == raw_arrays[DEPTH].shape and depth.dtype == np.uint16
    np.testing.assert_array_equal(depth, raw_arrays[DEPTH])


def test_unknown_codec_raises_clear_error(real_data):
    ((topic, msg),) = read_bag(real_data / SPOT / "compressed_qoi.bag").items()
    with pytest.raises(UnsupportedCompressionError) as info:
        compressed_to_numpy(msg, topic)
    text = str(info.value)
    assert topic in text and "'qoi; rgb8'" in text and "jpeg" in text and "compressedDepth" in text
    assert isinstance(info.value, ValueError)


# -- the same images from ROS 2 bags (converted with rosbags) -----------------------------------
@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_raw_bag_converted_to_ros2_decodes_identically(real_data, tmp_path, raw_arrays, storage):
    dst = tmp_path / f"raw_{storage}"
    convert([real_data / SPOT / "raw.bag"], dst, storage, 9, None, "file", None, None, [], [], [], [])
    suffix = ".db3" if storage == "sqlite3" else ".mcap"
    assert any(p.suffix == suffix for p in dst.iterdir())
    msgs = read_bag(dst)
    assert set(msgs) == set(raw_arrays)
    for topic, msg in msgs.items():
        np.testing.assert_array_equal(image_to_numpy(msg), raw_arrays[topic])
    ros1_compressed = read_bag(real_data / SPOT / "compressed.bag")
    convert(
        [real_data / SPOT / "compressed.bag"],
        tmp_path / "c",
        storage,
        9,
        None,
        "file",
        None,
        None,
        [],
        [],
        [],
        [],
    )
    for topic, msg in read_bag(tmp_path / "c").items():
        assert msg.format == ros1_compressed[topic].format
        np.testing.assert_array_equal(
            compressed_to_numpy(msg, topic), compressed_to_numpy(ros1_compressed[topic])
        )


# -- round trips through real rclpy messages ---------------------------------------------------
def _sample(encoding: str, rng: np.random.Generator, shape=(37, 53)) -> np.ndarray:
    from msg_adapters.images import ENCODINGS

    enc = ENCODINGS[encoding]
    full = shape if enc.channels == 1 else (*shape, enc.channels)
    if enc.dtype.kind == "f":
        return rng.uniform(0.2, 20.0, full).astype(enc.dtype)
    return rng.integers(0, np.iinfo(enc.dtype).max, full, endpoint=True).astype(enc.dtype)


ROUND_TRIP_ENCODINGS = ["bgra8", "bgr8", "rgb8", "rgba8", "mono8", "mono16", "16UC1", "32FC1"]


@pytest.mark.parametrize("encoding", ROUND_TRIP_ENCODINGS)
def test_image_round_trip_through_rclpy_serialization(encoding):
    from sensor_msgs.msg import Image

    arr = _sample(encoding, np.random.default_rng(7))
    msg = numpy_to_image(arr, encoding)
    assert msg.step == arr.shape[1] * arr.itemsize * (arr.shape[2] if arr.ndim == 3 else 1)
    cdr = serialize_message(msg)
    np.testing.assert_array_equal(image_to_numpy(deserialize_message(cdr, Image)), arr)
    # the same bytes as rosbags sees them in a bag
    np.testing.assert_array_equal(image_to_numpy(JAZZY.deserialize_cdr(cdr, "sensor_msgs/msg/Image")), arr)


def test_image_honours_step_padding_and_big_endian():
    from sensor_msgs.msg import Image

    arr = _sample("16UC1", np.random.default_rng(1), shape=(5, 7))
    padded = np.zeros((5, 7 * 2 + 6), np.uint8)  # 6 padding bytes per row
    padded[:, :14] = arr.astype(">u2").view(np.uint8).reshape(5, 14)
    msg = Image(height=5, width=7, encoding="16UC1", is_bigendian=1, step=20)
    msg.data = padded.tobytes()
    np.testing.assert_array_equal(image_to_numpy(msg), arr)
    bgr = _sample("bgr8", np.random.default_rng(2), shape=(4, 3))
    rows = np.zeros((4, 16), np.uint8)
    rows[:, :9] = bgr[:, :, ::-1].reshape(4, 9)  # rgb8 in the message
    as_list = Image(height=4, width=3, encoding="rgb8", step=16, data=rows.reshape(-1).tolist())
    np.testing.assert_array_equal(image_to_numpy(as_list), bgr)


def test_image_errors_name_the_problem():
    with pytest.raises(ImageEncodingError, match="bayer_rggb8"):
        numpy_to_image(np.zeros((2, 2), np.uint8), "bayer_rggb8")
    with pytest.raises(ImageEncodingError, match="float32"):
        numpy_to_image(np.zeros((2, 2), np.uint16), "32FC1")
    msg = numpy_to_image(np.zeros((4, 4), np.uint8), "mono8")
    msg.height = 8
    with pytest.raises(ImageEncodingError, match="data has 16 bytes"):
        image_to_numpy(msg)


@pytest.mark.parametrize(
    ("encoding", "fmt", "expected_format"),
    [
        ("bgr8", "png", "bgr8; png compressed bgr8"),
        ("bgra8", "png", "bgra8; png compressed bgra8"),
        ("mono8", "png", "mono8; png compressed "),
        ("16UC1", "png", "16UC1; png compressed "),
        ("16UC1", "compressedDepth", "16UC1; compressedDepth png"),
    ],
)
def test_lossless_compressed_round_trip(encoding, fmt, expected_format):
    from sensor_msgs.msg import CompressedImage

    arr = _sample(encoding, np.random.default_rng(3))
    if fmt == "compressedDepth":
        arr = np.minimum(arr, 9999).astype(np.uint16)  # the transport zeroes depth beyond depth_max
    msg = deserialize_message(serialize_message(numpy_to_compressed(arr, fmt, encoding)), CompressedImage)
    assert msg.format == expected_format
    np.testing.assert_array_equal(compressed_to_numpy(msg), arr)


def test_plain_format_strings_of_older_drivers():
    from sensor_msgs.msg import CompressedImage

    gray = np.tile(np.arange(64, dtype=np.uint8) * 4, (32, 1))
    for fmt in ("png", "jpeg", "jpg"):
        data = numpy_to_compressed(gray, "jpeg" if fmt == "jpg" else fmt, "mono8").data
        decoded = compressed_to_numpy(CompressedImage(format=fmt, data=data))
        assert decoded.shape == gray.shape and np.abs(decoded.astype(int) - gray).max() <= (
            0 if fmt == "png" else 8
        )
    with pytest.raises(UnsupportedCompressionError, match="'/cam/compressed'.*'tiff'"):
        compressed_to_numpy(CompressedImage(format="tiff", data=data), "/cam/compressed")


def test_jpeg_round_trip_is_close_and_drops_alpha():
    y, x = np.mgrid[0:64, 0:96]
    bgra = np.stack([x * 2, y * 3, (x + y), np.full_like(x, 255)], axis=2).astype(np.uint8)
    msg = numpy_to_compressed(bgra, "jpeg", "bgra8")
    assert msg.format == "bgra8; jpeg compressed bgr8"
    decoded = compressed_to_numpy(msg)
    assert decoded.shape == (64, 96, 3)
    assert np.abs(decoded.astype(float) - bgra[:, :, :3]).mean() < 2.0


def test_compressed_depth_32fc1_inverse_depth_quantisation():
    z = np.linspace(0.3, 9.9, 400, dtype=np.float32).reshape(20, 20)
    z[0, :4] = [np.nan, 0.0, 12.0, 0.1]  # no reading, no reading, beyond depth_max, too near for uint16
    msg = numpy_to_compressed(z, "compressedDepth", "32FC1")
    assert msg.format == "32FC1; compressedDepth png"
    decoded = compressed_to_numpy(msg)
    assert decoded.dtype == np.float32 and np.isnan(decoded[0, :4]).all()
    valid = np.isfinite(z) & (z > 0.2) & (z < 10)
    quant_a = 100.0 * 101.0  # depth_quantization * (depth_quantization + 1)
    step = z[valid] ** 2 / quant_a  # depth change of one inverse-depth quantum
    assert np.all(np.abs(decoded[valid] - z[valid]) <= step * 1.01 + 1e-6)


# -- CameraInfo ---------------------------------------------------------------------------------
def _zed2_calibration(real_data: Path) -> tuple[list[float], int, int, float]:
    text = (real_data / "terrasentia_zed2_calib" / "sensor_parameters.txt").read_text()
    fx, fy, cx, cy = (float(v) for v in re.search(r"intrinsics: \[([^\]]+)\]", text).group(1).split(","))
    width, height = (int(v) for v in re.search(r"resolution: \[([^\]]+)\]", text).group(1).split(","))
    baseline = float(re.search(r"Tlr = \[\[\s*\S+\s+\S+\s+\S+\s+(\S+)\]", text).group(1))
    return [fx, fy, cx, cy], width, height, baseline


def test_camera_info_round_trip_and_stereo_baseline(real_data):
    from sensor_msgs.msg import CameraInfo
    from std_msgs.msg import Header

    (fx, fy, cx, cy), width, height, baseline = _zed2_calibration(real_data)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    P = np.hstack([K, [[-fx * baseline], [0], [0]]])
    right = CameraModel(width, height, K, P, np.zeros(5), "plumb_bob", "zed_right_camera_optical_frame")
    msg = model_to_camera_info(right, Header(frame_id=right.frame_id))
    back = camera_info_to_model(deserialize_message(serialize_message(msg), CameraInfo))
    np.testing.assert_allclose(back.K, K)
    np.testing.assert_allclose(back.P, P)
    assert (back.width, back.height, back.frame_id) == (832, 468, "zed_right_camera_optical_frame")
    assert stereo_baseline(msg) == pytest.approx(0.11998532, abs=1e-9)
    assert stereo_baseline(back) == pytest.approx(baseline)
    # ROS 1 field names (K, P, D, R) as rosbags deserialises a ROS 1 bag
    noetic = get_typestore(Stores.ROS1_NOETIC)
    ros1_cls = noetic.types["sensor_msgs/msg/CameraInfo"]
    header = noetic.types["std_msgs/msg/Header"](0, noetic.types["builtin_interfaces/msg/Time"](0, 0), "cam")
    roi = noetic.types["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
    ros1 = ros1_cls(
        header, height, width, "plumb_bob", np.zeros(5), K.ravel(), np.eye(3).ravel(), P.ravel(), 0, 0, roi
    )
    assert stereo_baseline(ros1) == pytest.approx(0.11998532, abs=1e-9)
    assert camera_info_to_model(ros1).frame_id == "cam"


# -- poses ------------------------------------------------------------------------------------
def _random_rigid(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3) * 10
    return T


def test_pose_matrix_round_trips():
    from geometry_msgs.msg import PoseStamped, TransformStamped
    from nav_msgs.msg import Odometry

    rng = np.random.default_rng(11)
    flips = [
        np.diag([1.0, -1.0, -1.0, 1.0]),
        np.diag([-1.0, 1.0, -1.0, 1.0]),
        np.diag([-1.0, -1.0, 1.0, 1.0]),
    ]
    for T in [_random_rigid(rng) for _ in range(50)] + flips:  # 180-degree turns: Shepperd's branches
        np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-12)
        stamp = 1_700_000_000_123_456_789
        odom = deserialize_message(serialize_message(matrix_to_odometry(T, stamp)), Odometry)
        assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
        assert stamp_to_ns(odom.header.stamp) == stamp
        np.testing.assert_allclose(odometry_to_matrix(odom), T, atol=1e-12)
        ps = deserialize_message(serialize_message(matrix_to_pose_stamped(T, stamp, "odom")), PoseStamped)
        np.testing.assert_allclose(pose_stamped_to_matrix(ps), T, atol=1e-12)
        ts = matrix_to_transform_stamped(T, ns_to_stamp(stamp), "odom", "base_link")
        cdr = serialize_message(ts)
        np.testing.assert_allclose(
            transform_stamped_to_matrix(deserialize_message(cdr, TransformStamped)), T, atol=1e-12
        )
        rosbags_ts = JAZZY.deserialize_cdr(cdr, "geometry_msgs/msg/TransformStamped")
        np.testing.assert_allclose(transform_stamped_to_matrix(rosbags_ts), T, atol=1e-12)


def test_non_rigid_matrix_is_rejected():
    with pytest.raises(ValueError, match="rigid"):
        matrix_to_pose(np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="4x4"):
        matrix_to_pose(np.eye(3))


# -- PointCloud2 -----------------------------------------------------------------------------
CLOUD_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1"), ("id", "<u4"), ("rgb", "<f4")]
)


def test_pointcloud2_round_trip_with_osiris_fields():
    from sensor_msgs.msg import PointCloud2

    rng = np.random.default_rng(5)
    cloud = np.zeros(1000, CLOUD_DTYPE)
    for name in "xyz":
        cloud[name] = rng.normal(size=1000)
    cloud["label"] = rng.integers(0, 8, 1000)
    cloud["id"] = rng.integers(0, 2**32, 1000, dtype=np.uint64)
    colors = rng.integers(0, 256, (1000, 3)).astype(np.uint8)
    cloud["rgb"] = pack_rgb(colors)
    msg = array_to_pointcloud2(cloud)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "label", "id", "rgb"] and msg.is_dense
    cdr = serialize_message(msg)
    for decoded in (
        pointcloud2_to_array(deserialize_message(cdr, PointCloud2)),
        pointcloud2_to_array(JAZZY.deserialize_cdr(cdr, "sensor_msgs/msg/PointCloud2")),
    ):
        for name in CLOUD_DTYPE.names:
            np.testing.assert_array_equal(decoded[name], cloud[name])
        np.testing.assert_array_equal(unpack_rgb(decoded["rgb"]), colors)
    np.testing.assert_array_equal(unpack_rgb(cloud["rgb"].view(np.uint32)), colors)


def test_pointcloud2_honours_point_step_row_step_and_big_endian():
    from sensor_msgs.msg import PointCloud2, PointField

    # an organised 2 x 3 big-endian cloud: x,y,z float32 at 0/4/8, label uint16 at 16, 32-byte points,
    # rows padded to 100 bytes
    points = np.zeros(
        (2, 3),
        np.dtype(
            {
                "names": ["x", "y", "z", "label"],
                "formats": [">f4"] * 3 + [">u2"],
                "offsets": [0, 4, 8, 16],
                "itemsize": 32,
            }
        ),
    )
    points["x"] = np.arange(6).reshape(2, 3)
    points["y"], points["z"], points["label"] = -1.5, 2.25, [[1, 2, 3], [4, 5, 65535]]
    data = np.zeros((2, 100), np.uint8)
    data[:, :96] = points.view(np.uint8).reshape(2, 96)
    msg = PointCloud2(height=2, width=3, is_bigendian=True, point_step=32, row_step=100, is_dense=True)
    msg.fields = [
        PointField(name=n, offset=o, datatype=t, count=1)
        for n, o, t in [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("label", 16, 4)]
    ]
    msg.data = data.tobytes()
    cloud = pointcloud2_to_array(msg)
    assert cloud.shape == (6,) and cloud.dtype["x"].isnative
    np.testing.assert_array_equal(cloud["x"], np.arange(6))
    np.testing.assert_array_equal(cloud["label"], [1, 2, 3, 4, 5, 65535])
    assert np.all(cloud["z"] == 2.25)


# -- markers ------------------------------------------------------------------------------------
@pytest.mark.parametrize("ns", ["mesh", "m", "abcdefg"])  # the corner arrays' CDR offsets and padding vary
@pytest.mark.parametrize("per_vertex", [True, False])
def test_mesh_marker_cdr_is_the_serialised_mesh_marker(ns, per_vertex):
    from visualization_msgs.msg import Marker

    rng = np.random.default_rng(4)
    vertices = rng.normal(0.0, 5.0, (500, 3))
    triangles = rng.integers(0, 500, (900, 3))
    colors = rng.integers(0, 256, (500, 3)).astype(np.uint8) if per_vertex else (0.1, 0.2, 0.3)
    want = deserialize_message(serialize_message(mesh_marker(vertices, triangles, colors, 7, "odom", ns, 2)),
                               Marker)
    got = deserialize_message(mesh_marker_cdr(vertices, triangles, colors, 7, "odom", ns, 2), Marker)
    assert got == want and len(got.points) == 2700 and len(got.colors) == (2700 if per_vertex else 0)
    assert (got.points[5].x, got.points[5].z) == (vertices[triangles[1, 2], 0], vertices[triangles[1, 2], 2])
    assert got.ns == ns and got.header.frame_id == "odom" and got.type == Marker.TRIANGLE_LIST
    empty = deserialize_message(mesh_marker_cdr(vertices[:0], triangles[:0], colors if not per_vertex
                                                else colors[:0], 7), Marker)
    assert not empty.points and not empty.colors
    vertices[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        mesh_marker_cdr(vertices, triangles, colors, 7)


def test_marker_builders():
    from visualization_msgs.msg import Marker, MarkerArray

    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], np.uint8)
    stamp = 5_000_000_001
    mesh = mesh_marker(vertices, triangles, colors, stamp)
    assert mesh.type == Marker.TRIANGLE_LIST and len(mesh.points) == 6 and len(mesh.colors) == 6
    assert (mesh.points[4].x, mesh.points[4].z) == (1.0, 0.5)  # second triangle's middle corner = vertex 3
    assert (mesh.colors[3].g, mesh.colors[3].a) == (1.0, 1.0)  # vertex 1 is green
    spheres = sphere_list_marker(vertices, 0.2, (0.1, 0.2, 0.3, 0.4), stamp, ns="plants", marker_id=3)
    assert spheres.type == Marker.SPHERE_LIST and spheres.scale.x == pytest.approx(0.2)
    assert spheres.color.a == pytest.approx(0.4) and not spheres.colors
    lines = line_list_marker(vertices[[0, 1, 1, 3]].reshape(2, 2, 3), 0.05, (1.0, 1.0, 0.0), stamp)
    assert lines.type == Marker.LINE_LIST and len(lines.points) == 4
    text = text_marker((1, 2, 3), "row 4", 0.5, (1.0, 1.0, 1.0), stamp)
    assert text.type == Marker.TEXT_VIEW_FACING and text.text == "row 4" and text.pose.position.z == 3.0
    clear = delete_all_marker(stamp)
    assert clear.action == Marker.DELETEALL
    array = deserialize_message(
        serialize_message(marker_array([clear, mesh, spheres, lines, text])), MarkerArray
    )
    assert [m.type for m in array.markers[1:]] == [
        Marker.TRIANGLE_LIST,
        Marker.SPHERE_LIST,
        Marker.LINE_LIST,
        Marker.TEXT_VIEW_FACING,
    ]
    assert stamp_to_ns(array.markers[1].header.stamp) == stamp
    with pytest.raises(ValueError, match="3 colours for 4 vertices"):
        mesh_marker(vertices, triangles, colors[:3], stamp)
    with pytest.raises(ValueError, match="3 colours for 4 vertices"):
        mesh_marker_cdr(vertices, triangles, colors[:3], stamp)
    with pytest.raises(ValueError, match="outside"):
        mesh_marker(vertices, [[0, 1, 4]], colors, stamp)
    with pytest.raises(ValueError, match="3 colours for 4 points"):
        sphere_list_marker(vertices, 0.1, colors[:3], stamp)


def _imu_message(accel=(0.1, -0.2, 9.8), gyro=(0.01, 0.02, -0.3), stamp_ns=1_700_000_000_123_456_789):
    from sensor_msgs.msg import Imu

    from msg_adapters.stamps import make_header

    msg = Imu()
    msg.header = make_header(stamp_ns, "zed_imu_link")
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = accel
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = gyro
    msg.orientation_covariance[0] = -1.0  # no orientation, as our simulator writes it
    msg.linear_acceleration_covariance[0] = msg.angular_velocity_covariance[0] = 1e-4
    return msg


def test_imu_adapter_reads_rclpy_and_bag_messages_and_names_what_is_wrong(tmp_path):
    from sensor_msgs.msg import Imu

    msg = deserialize_message(serialize_message(_imu_message()), Imu)  # a real message over the wire
    stamp, accel, gyro = imu_to_numpy(msg, "/zed/zed_node/imu/data")
    assert stamp == 1_700_000_000_123_456_789
    assert accel.tolist() == pytest.approx([0.1, -0.2, 9.8])
    assert gyro.tolist() == pytest.approx([0.01, 0.02, -0.3])
    # the same through rosbags' deserialiser (what the offline evaluation reads)
    ts = get_typestore(Stores.ROS2_JAZZY)
    bag_msg = ts.deserialize_cdr(serialize_message(_imu_message()), "sensor_msgs/msg/Imu")
    assert imu_to_numpy(bag_msg)[1].tolist() == pytest.approx(accel.tolist())
    bad = {
        "not finite": _imu_message(accel=(np.nan, 0.0, 9.8)),
        "norm 0": _imu_message(accel=(0.0, 0.0, 0.0)),
        "beyond a MEMS IMU's range": _imu_message(gyro=(0.0, 0.0, 100.0)),
    }
    no_accel = _imu_message()
    no_accel.linear_acceleration_covariance[0] = -1.0
    bad["has no linear_acceleration"] = no_accel
    for what, m in bad.items():
        with pytest.raises(ImuMessageError, match=re.escape(what)) as err:
            imu_to_numpy(m, "/zed/zed_node/imu/data")
        assert "/zed/zed_node/imu/data" in str(err.value)
    short = ts.deserialize_cdr(serialize_message(_imu_message()), "sensor_msgs/msg/Imu")
    short.angular_velocity_covariance = np.zeros(6)  # a ROS 1 conversion gone wrong
    with pytest.raises(ImuMessageError, match="angular_velocity_covariance has 6 values, expected 9"):
        imu_to_numpy(short, "imu")
    assert issubclass(ImuMessageError, ValueError)  # the nodes' guard logs ValueErrors and goes on


def _imu_result(read, *args):
    try:
        stamp, accel, gyro = read(*args)
    except ImuMessageError as err:
        return str(err)
    return stamp, accel.dtype, accel.tolist(), gyro.dtype, gyro.tolist()


def test_imu_from_cdr_bytes_is_the_adapter_of_the_deserialised_message():
    """keyframe_node's raw IMU subscription: the same samples and the same refusals as imu_to_numpy of
    the message rclpy would have built, for every frame_id length (the doubles' CDR alignment)."""
    from sensor_msgs.msg import Imu

    from msg_adapters.imu import imu_cdr_to_numpy

    messages = []
    for n in range(17):
        m = _imu_message(accel=(0.1 * n, -0.2, 9.8), gyro=(0.01, 0.02 * n, -0.3),
                         stamp_ns=1_700_000_000_000_000_007 + n)
        m.header.frame_id = "f" * n
        m.orientation.w, m.orientation_covariance[4] = 0.5, 0.25 * n
        messages.append(m)
    messages += [_imu_message(accel=(np.nan, 0.0, 9.8)), _imu_message(accel=(0.0, 0.0, 0.0)),
                 _imu_message(gyro=(0.0, 0.0, 100.0)), _imu_message(gyro=(np.inf, 0.0, 0.0))]
    for field in ("linear_acceleration_covariance", "angular_velocity_covariance", "orientation_covariance"):
        for value in (-1.0, np.nan):
            m = _imu_message()
            getattr(m, field)[0 if value == -1.0 else 5] = value
            messages.append(m)
    results = []
    for m in messages:
        cdr = serialize_message(m)
        expected = _imu_result(imu_to_numpy, deserialize_message(cdr, Imu), "/imu")
        assert _imu_result(imu_cdr_to_numpy, cdr, "/imu") == expected
        results.append(expected)
    assert results[3] == (1_700_000_000_000_000_010, np.float64, [0.1 * 3, -0.2, 9.8],
                          np.float64, [0.01, 0.02 * 3, -0.3])
    refused = [r for r in results if isinstance(r, str)]
    assert len(refused) == 4 + 5  # every bad message; an orientation_covariance[0] of -1 is fine
    assert any("has no angular_velocity" in r for r in refused)
    # the same message in big-endian CDR (encapsulation 0x0000): every number byte-swapped
    le = serialize_message(messages[5])
    assert le[:2] == b"\x00\x01"
    be = bytearray(le)
    be[1] = 0x00
    frame_end = 16 + int.from_bytes(le[12:16], "little")
    for lo, hi in ((4, 8), (8, 12), (12, 16)):  # sec, nanosec, the string's length
        be[lo:hi] = le[lo:hi][::-1]
    start = 4 + ((frame_end - 4 + 7) & ~7)
    for k in range(37):
        at = start + 8 * k
        be[at:at + 8] = le[at:at + 8][::-1]
    assert _imu_result(imu_cdr_to_numpy, bytes(be), "/imu") == results[5]
