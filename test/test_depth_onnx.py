"""The onnx depth backend: our training script for a few steps (CI), the model card's sha256 check, the
contract for a user's own ONNX model (metric and relative inverse depth fitted to stereo matches, on
tiny models built here), and depth_node publishing over DDS."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig, fit_affine, row_matches

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

pytestmark = pytest.mark.timeout(600)

FX, BASELINE, W, H = 300.0, 0.12, 320, 192
CAMERA = StereoCamera(FX, FX, W / 2, H / 2, BASELINE, 0.0, W, H)


def two_plane_pair(d_left: float = 12.0, d_right: float = 24.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random-texture stereo pair: left half of the image at disparity d_left, right half at d_right
    (fronto-parallel planes); returns left, right (grey) and the true disparity."""
    rng = np.random.default_rng(3)
    tex = cv2.resize((rng.random((H // 3, (W + 64) // 3)) * 255).astype(np.uint8), (W + 64, H),
                     interpolation=cv2.INTER_NEAREST)
    tex = cv2.GaussianBlur(tex, (3, 3), 0)
    disp = np.where(np.arange(W)[None, :] < W // 2, d_left, d_right) * np.ones((H, 1))
    left = tex[:, 32:32 + W].copy()
    xs = np.arange(W)[None, :] + 32 - disp  # left pixel x sees texture column x; right sees it at x - d
    right = np.zeros_like(left)
    for y in range(H):  # right(x) = texture at x + d (inverse warp, both planes)
        cols = np.arange(W) + 32
        right[y] = np.interp(cols, xs[y], tex[y, 32:32 + W]).astype(np.uint8)
    return left, right, disp


def constant_model(path: Path, output: np.ndarray, metadata: dict[str, str], dynamic: bool = False) -> None:
    """An ONNX model with our input contract whose output is ``output`` (1,1,h,w) whatever the image
    (plus 0 x the image mean, so the input is used)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    shape = ["N", 3, "H", "W"] if dynamic else [1, 3, H, W]
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["m"], keepdims=1),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["const", "z"], ["out"]),
    ]
    graph = helper.make_graph(
        nodes, "constant_depth",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 1, *output.shape[-2:]])],
        [numpy_helper.from_array(output.astype(np.float32).reshape(1, 1, *output.shape[-2:]), "const"),
         numpy_helper.from_array(np.zeros(1, np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def test_fit_affine_rejects_outliers() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.1, 1.0, 200)
    y = 30.0 * x + 2.0 + rng.normal(0, 0.05, 200)
    y[:30] += rng.uniform(5, 20, 30)  # mismatches
    a, b = fit_affine(x, y, shift=True)
    assert a == pytest.approx(30.0, rel=0.02) and b == pytest.approx(2.0, abs=0.2)
    assert fit_affine(x[:2], y[:2], shift=True) is None


def test_row_matches_are_the_true_disparities_and_only_those() -> None:
    """The fit's sparse stereo matches (corners tracked left -> right and back) on the two-plane pair:
    hundreds, at the true disparity to 0.05 px but for a few corners at the planes' seam (the right
    image shows the other plane there) or whose window leaves the right image; none against an
    unrelated image, a pair 3 rows out of rectification or a flat one; the disparity range holds."""
    left, right, disp = two_plane_pair()
    xy, d = row_matches(left, right, 1.0, 72.0, 400)
    truth = disp[np.rint(xy[:, 1]).astype(int), np.rint(xy[:, 0]).astype(int)]
    off = np.abs(d - truth) >= 0.05
    near_seam = np.abs(xy[:, 0] - W // 2) <= 12 + 5
    at_border = (xy[:, 0] - d < 5) | (xy[:, 1] < 5) | (xy[:, 1] >= H - 5)
    assert len(d) > 300 and off.mean() < 0.05 and np.all(near_seam[off] | at_border[off])
    assert {12.0, 24.0} <= set(np.unique(truth))
    assert len(row_matches(left, np.ascontiguousarray(right[::-1, ::-1]), 1.0, 72.0, 400)[1]) == 0
    assert len(row_matches(left, np.roll(right, 3, axis=0), 1.0, 72.0, 400)[1]) == 0
    assert len(row_matches(np.full_like(left, 90), np.full_like(right, 90), 1.0, 72.0, 400)[1]) == 0
    far_cut = row_matches(left, right, 13.0, 72.0, 400)[1]
    assert len(far_cut) > 100 and far_cut.min() >= 13.0


def test_users_relative_inverse_depth_model_is_fitted_to_stereo_matches(tmp_path) -> None:
    """A MiDaS-like model (affine-invariant inverse depth, coarser than the image, dynamic input size)
    becomes metric through the per-keyframe scale/shift fit to the sparse stereo matches."""
    left, right, disp = two_plane_pair()
    relative = cv2.resize((disp - 5.0) / 40.0, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)
    path = tmp_path / "midas_like.onnx"
    constant_model(path, relative, {"osiris_output": "relative_inverse_depth", "osiris_input_size": "160,96"},
                   dynamic=True)
    net = OnnxDepth(CAMERA, OnnxDepthConfig(model=str(path)))
    assert net.fit == "scale_shift" and net.input_size == (160, 96)
    z = net.depth(left, right)
    z_true = FX * BASELINE / disp
    inner = np.zeros_like(disp, bool)
    inner[10:-10, 20:W // 2 - 10] = inner[10:-10, W // 2 + 10:-20] = True
    rel = np.abs(z[inner] - z_true[inner]) / z_true[inner]
    assert np.isfinite(z[inner]).all() and np.median(rel) < 0.03
    with pytest.raises(ValueError, match="right image"):
        net.depth(left)
    with pytest.raises(ValueError, match="needs fit=scale_shift"):
        OnnxDepth(CAMERA, OnnxDepthConfig(model=str(path), fit="none"))


def test_users_metric_depth_model_and_the_card_sha256(tmp_path) -> None:
    _, _, disp = two_plane_pair()
    path = tmp_path / "metric.onnx"
    constant_model(path, FX * BASELINE / disp, {"osiris_output": "depth"})
    z = OnnxDepth(CAMERA, OnnxDepthConfig(model=str(path))).depth(np.zeros((H, W, 3), np.uint8))
    np.testing.assert_allclose(z, FX * BASELINE / disp, rtol=1e-4)
    (tmp_path / "metric.json").write_text(json.dumps({"sha256": "0" * 64}))
    with pytest.raises(ValueError, match="sha256"):
        OnnxDepth(CAMERA, OnnxDepthConfig(model=str(path)))
    with pytest.raises(ValueError, match="no such file"):
        OnnxDepth(CAMERA, OnnxDepthConfig(model=str(tmp_path / "missing.onnx")))
    with pytest.raises(ValueError, match="output="):
        (tmp_path / "metric.json").unlink()
        OnnxDepth(CAMERA, OnnxDepthConfig(model=str(path), output="heights"))


@pytest.fixture(scope="module")
def trained(small_farm, tmp_path_factory) -> Path:  # noqa: F811
    """scripts/train_depth.py for a few steps on the small farm (what CI runs so that it cannot rot)."""
    import train_depth

    work = tmp_path_factory.mktemp("depth_model")
    out = work / "depth_test.onnx"
    common = ["--bag", str(small_farm.bag), "--out", str(out), "--max-pairs", "4", "--batch", "2",
              "--gt-weight", "0.5", "--random-farms", "1", "--farm-views", "2", "--farm-seed", "7",
              "--init", str(ROOT / "models" / "depth_pydnet.onnx"),
              "--cache", str(work / "cache"), "--checkpoint", str(work / "ck.pt")]
    assert train_depth.main([*common, "--steps", "1"]) == 0  # a first chunk, then resumed at half size
    assert len(list((work / "cache").glob("*.npz"))) == 2  # the bag's pairs and the random farm's
    assert train_depth.main([*common, "--resume", "--steps", "2", "--train-scale", "2",
                             "--val-bag", str(small_farm.bag), str(small_farm.bag), "--val-every-m", "1", "2",
                             "--val-limit", "1"]) == 0
    return out


def test_warm_start_takes_the_weights_of_an_exported_model(trained, tmp_path) -> None:
    """--init: the torch network loaded from our ONNX export gives what onnxruntime gives; an ONNX
    model of another network is refused."""
    import onnxruntime as ort
    import torch

    from osiris_ros.perception.depth_training import PyDNetLite, load_onnx_weights

    model = PyDNetLite()
    load_onnx_weights(model, str(trained))
    image = np.random.default_rng(0).random((1, 3, 96, 160), dtype=np.float32)
    with torch.no_grad():
        ours = model.eval()(torch.from_numpy(image)).numpy()
    session = ort.InferenceSession(str(trained), providers=["CPUExecutionProvider"])
    assert np.allclose(ours, session.run(None, {"image": image})[0], atol=1e-5)
    other = tmp_path / "other.onnx"
    constant_model(other, np.ones((1, 1, 12, 20), np.float32), {})
    with pytest.raises(ValueError, match="not an export of this network"):
        load_onnx_weights(PyDNetLite(), str(other))


def test_random_farm_pairs_are_stereo_pairs_with_exact_disparity(trained) -> None:
    """The random-farm data step (cached by the training run): two pairs at the input size whose exact
    disparities of the two views agree where both see the same surface, images whose left-to-right
    warp by that disparity matches (one photometry for both views), and another look in each pair."""
    cache = trained.parent / "cache"
    pairs = dict(np.load(next(cache.glob("farm7_*.npz"))))
    assert pairs["left"].shape == pairs["right"].shape == (2, 3, 192, 320)
    assert not pairs["proxy"].any()
    ys, xs = np.mgrid[0:192, 0:320]
    for i in range(2):
        d = pairs["truth"][i, 0].astype(np.float64)
        d_right = pairs["truth_right"][i, 0].astype(np.float64)
        assert 0.5 < (d > 0).mean() < 1.0  # the sky has no disparity
        x_right = np.rint(xs - d * 320).astype(int)
        inside = (d > 0) & (x_right >= 0)
        seen = d_right[ys[inside], x_right[inside]]
        rel = np.abs(seen - d[inside]) / d[inside]
        assert np.median(rel) < 0.02 and (rel < 0.1).mean() > 0.85  # the rest: occluded in the right view
        left = pairs["left"][i].astype(np.float64)
        right = pairs["right"][i].astype(np.float64)
        warped = np.abs(right[:, ys[inside], x_right[inside]] - left[:, inside])
        assert np.median(warped) < 0.7 * np.median(np.abs(right - left)[:, inside])  # + noise per view
    assert abs(pairs["left"][0].mean() - pairs["left"][1].mean()) > 1.0


def test_training_script_exports_a_model_the_backend_loads(trained, small_farm) -> None:  # noqa: F811
    from osiris_ros.perception.depth_data import bag_stereo_keyframes

    card = json.loads(trained.with_suffix(".json").read_text())
    assert card["output"] == "disparity_share" and card["input_size"] == [160, 96]
    assert card["training"]["steps"] == 2 and card["training"]["random_farms"]["seeds"] == [7, 7]
    assert card["training"]["init"].startswith(str(ROOT / "models" / "depth_pydnet.onnx"))
    assert [v["every_m"] for v in card["validation"]] == [1.0, 2.0] and card["validation"][0]["pixels"] > 0
    camera, frames = bag_stereo_keyframes(small_farm.bag, limit=1)
    k = next(iter(frames))
    net = OnnxDepth(camera, OnnxDepthConfig(model=str(trained)))
    z = net.depth(k.left, k.right)
    assert z.shape == k.left.shape[:2] and z.dtype == np.float32
    known = z[np.isfinite(z)]
    assert known.size > 0 and known.min() >= 0.5 and known.max() <= 10.0


def test_depth_node_onnx_backend_over_dds(trained, small_farm, ros_context, spawn_node, tmp_path) -> None:  # noqa: F811
    """depth_node with backend onnx (our exported model) answers a keyframe with a depth image of the
    keyframe's size and stamp; a wrong model path is a one-line start-up error (exit 2)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo, Image

    from msg_adapters.camera_info import camera_info_to_model, model_to_camera_info
    from msg_adapters.images import image_to_numpy, numpy_to_image
    from msg_adapters.stamps import make_header
    from osiris_ros.nodes.qos import reliable_qos
    from osiris_ros.odometry.offline import BagTopics
    from osiris_ros.perception.depth_data import bag_stereo_keyframes
    from osiris_ros.playback.bag_source import BagSource

    model = tmp_path / "m.onnx"
    shutil.copy(trained, model)
    shutil.copy(trained.with_suffix(".json"), model.with_suffix(".json"))
    bad = spawn_node("osiris_ros.nodes.depth_node", ["--ros-args", "-p", "backend:=onnx",
                                                      "-p", f"onnx.model:={tmp_path / 'none.onnx'}"])
    camera, frames = bag_stereo_keyframes(small_farm.bag, limit=1)
    k = next(iter(frames))
    topics = BagTopics()
    with BagSource(small_farm.bag) as bag:
        infos = {}
        for m in bag.messages([topics.left_info, topics.right_info]):
            infos.setdefault(m.topic, camera_info_to_model(bag.deserialize(m.cdr, m.msgtype)))
            if len(infos) == 2:
                break
    proc = spawn_node("osiris_ros.nodes.depth_node", ["--ros-args", "-p", "backend:=onnx",
                                                       "-p", f"onnx.model:={model}"])
    node = rclpy.create_node("test_depth_client", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    got: list = []
    node.create_subscription(Image, "/osiris/keyframe/depth", got.append, reliable_qos())
    pubs = {name: node.create_publisher(Image, f"/osiris/keyframe/{name}/image_rect", reliable_qos())
            for name in ("left", "right")}
    infos_pub = {name: node.create_publisher(CameraInfo, f"/osiris/keyframe/{name}/camera_info",
                                             reliable_qos()) for name in ("left", "right")}
    deadline = time.monotonic() + 60
    while not all(p.get_subscription_count() for p in (*pubs.values(), *infos_pub.values())):
        assert proc.poll() is None, proc.log()
        assert time.monotonic() < deadline, "depth_node did not subscribe"
        ex.spin_once(timeout_sec=0.1)
    header = make_header(k.stamp_ns, "zed_left_camera_optical_frame")
    for name, topic in (("left", topics.left_info), ("right", topics.right_info)):
        infos_pub[name].publish(model_to_camera_info(infos[topic], header))
    ex.spin_once(timeout_sec=0.2)
    pubs["left"].publish(numpy_to_image(k.left, "bgr8", header))
    pubs["right"].publish(numpy_to_image(k.right, "bgr8", header))
    deadline = time.monotonic() + 120
    while not got:
        assert proc.poll() is None, proc.log()
        assert time.monotonic() < deadline, f"no depth from depth_node:\n{proc.log()}"
        ex.spin_once(timeout_sec=0.1)
    depth = image_to_numpy(got[0])
    assert depth.shape == k.left.shape[:2] and np.isfinite(depth).mean() > 0.5
    assert got[0].header.stamp.sec == header.stamp.sec and got[0].header.stamp.nanosec == header.stamp.nanosec
    assert bad.wait(timeout=60) == 2 and "model=" in bad.log() and "no such file" in bad.log()
    node.destroy_node()
