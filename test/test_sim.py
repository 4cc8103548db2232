"""Synthetic farm: generator, renderer realism (ORB, SGBM vs ground truth), bag contents, ground truth."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sim_fixtures import DEMO_PROFILE, SMALL_FARM_SECONDS, small_farm  # noqa: F401 (fixture)

from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig
from osiris_ros.semantics import PRODUCE_IDS, TRAVERSABLE_IDS
from osiris_ros.sim.bag_writer import COMPRESSED_FORMAT
from osiris_ros.sim.camera import HD720_INTRINSICS, StereoCamera, read_hd720_intrinsics
from osiris_ros.sim.dataset import ExistingRunError, make_farm_bag
from osiris_ros.sim.farm import generate_farm, load_farm, load_trajectory
from osiris_ros.sim.profile import SectionProfile, load_profile, profile_from_dict
from osiris_ros.sim.renderer import StereoRenderer, render_ground_truth

TS = get_typestore(Stores.ROS2_JAZZY)
ZED = "/zed/zed_node"


def _tiny_profile():
    """The demo profile shrunk to two short sections (fast generation for determinism tests)."""
    p = load_profile(DEMO_PROFILE)
    secs = tuple(replace(s, lines=3, line_length=6.0) for s in p.sections)
    traj = replace(p.trajectory, lanes=((0, 0), (0, 1)))
    return replace(p, sections=secs, trajectory=traj)


@pytest.fixture(scope="module")
def renderer(small_farm):  # noqa: F811
    farm = load_farm(small_farm.farm_dir)
    return StereoRenderer(farm), load_trajectory(small_farm.farm_dir)


def _left_images(bag_dir, every=10):
    with Reader(bag_dir) as r:
        conns = [c for c in r.connections if c.topic == f"{ZED}/left/image_rect_color/compressed"]
        for k, (c, _, raw) in enumerate(r.messages(connections=conns)):
            if k % every == 0:
                msg = TS.deserialize_cdr(raw, c.msgtype)
                yield cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)


def test_camera_intrinsics_from_calibration(real_data):
    calib = real_data / "terrasentia_zed2_calib" / "sensor_parameters.txt"
    fx, fy, cx, cy = read_hd720_intrinsics(calib)
    assert (fx, fy, cx, cy) == pytest.approx(HD720_INTRINSICS)  # the built-in ZED factory values
    hd = StereoCamera.zed2i("hd720", (fx, fy, cx, cy))
    assert (hd.width, hd.height, hd.fx, hd.cx) == (
        1280,
        720,
        pytest.approx(527.209, abs=1e-3),
        pytest.approx(627.528, abs=1e-3),
    )
    vga = StereoCamera.zed2i("vga", (fx, fy, cx, cy))
    assert (vga.width, vga.height) == (672, 376)
    assert vga.fx == pytest.approx(527.209 * 0.525, rel=1e-6) and vga.fx == vga.fy
    assert vga.P(right=True)[0, 3] == pytest.approx(-vga.fx * 0.12)


def test_orb_finds_many_well_spread_features(small_farm):  # noqa: F811
    orb = cv2.ORB_create(nfeatures=2000)
    for img in _left_images(small_farm.bag, every=15):
        kps = orb.detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), None)
        assert len(kps) >= 500
        h, w = img.shape[:2]
        pts = np.array([k.pt for k in kps])
        cells = np.zeros((4, 4), int)
        np.add.at(cells, ((pts[:, 1] * 4 / h).astype(int), (pts[:, 0] * 4 / w).astype(int)), 1)
        # the sky (top band) may be featureless; the rest of the image must be covered
        assert (cells[1:] >= 5).sum() >= 11, cells
        assert (cells >= 5).sum() >= 12, cells


def test_sgbm_disparity_matches_ground_truth_depth(renderer):
    r, traj = renderer
    cam = r.camera
    stereo = StereoDepth(cam.fx, cam.baseline, StereoDepthConfig(max_depth=10.0))
    for k in (0, len(traj.times) // 2):
        f = r.render(traj.T[k] @ r.farm.T_base_camera)
        depth = stereo.depth(f.left, f.right)
        valid = np.isfinite(depth) & np.isfinite(f.depth) & (f.depth < 10.0)
        valid[:, :64] = False
        assert valid.mean() > 0.4
        rel = np.abs(depth[valid] - f.depth[valid]) / f.depth[valid]
        assert np.median(rel) <= 0.05, np.median(rel)


def test_ground_truth_renderer_matches_geometry(small_farm):  # noqa: F811
    farm = load_farm(small_farm.farm_dir)
    traj = load_trajectory(small_farm.farm_dir)
    assert np.allclose(traj.T[0], np.eye(4))
    cam = farm.camera
    T_cam = traj.T[0] @ farm.T_base_camera
    depth, labels = render_ground_truth(farm, T_cam, cam)
    assert depth.shape == labels.shape == (cam.height, cam.width) and depth.dtype == np.float32
    assert np.array_equal(np.isnan(depth), labels == 6)
    # bottom-centre pixel hits the (nearly flat) ground at the analytic depth, on ground classes
    v = cam.height - 1
    below_axis = np.arctan((v - cam.cy) / cam.fy)
    dep = np.deg2rad(farm.camera_pitch_deg) + below_axis
    z_expected = farm.camera_height / np.sin(dep) * np.cos(below_axis)
    assert depth[v, cam.width // 2] == pytest.approx(z_expected, rel=0.05)
    assert set(np.unique(labels[v - 20 :, cam.width // 3 : 2 * cam.width // 3])) <= TRAVERSABLE_IDS | {1}
    # inside the row (4 s later), bushes fill both sides of the view as produce
    _, labels_in = render_ground_truth(farm, traj.T[60] @ farm.T_base_camera, cam)
    assert np.isin(labels_in[:, : cam.width // 4], list(PRODUCE_IDS)).mean() > 0.3
    assert np.isin(labels_in[:, -cam.width // 4 :], list(PRODUCE_IDS)).mean() > 0.3
    # the stereo renderer's left ground truth is the same
    frame = StereoRenderer(farm).render(T_cam)
    assert np.array_equal(frame.labels, labels)
    assert np.allclose(frame.depth, depth, equal_nan=True)
    # rendering is deterministic (seeded sensor noise), and left and right images differ by parallax
    again = StereoRenderer(farm).render(T_cam)
    assert np.array_equal(again.left, frame.left) and np.array_equal(again.right, frame.right)
    assert not np.array_equal(frame.left, frame.right)


def test_bag_mcap_compressed_contents(small_farm):  # noqa: F811
    n = int(round(SMALL_FARM_SECONDS * 15))
    traj = load_trajectory(small_farm.farm_dir)
    with Reader(small_farm.bag) as r:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
        assert topics == {
            f"{ZED}/left/image_rect_color/compressed": ("sensor_msgs/msg/CompressedImage", n),
            f"{ZED}/right/image_rect_color/compressed": ("sensor_msgs/msg/CompressedImage", n),
            f"{ZED}/left/camera_info": ("sensor_msgs/msg/CameraInfo", n),
            f"{ZED}/right/camera_info": ("sensor_msgs/msg/CameraInfo", n),
            "/ground_truth/odom": ("nav_msgs/msg/Odometry", n),
            "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
            f"{ZED}/imu/data": ("sensor_msgs/msg/Imu", topics[f"{ZED}/imu/data"][1]),
        }
        assert topics[f"{ZED}/imu/data"][1] == pytest.approx(200 * (n - 1) / 15, abs=2)  # 200 Hz
        stamps: dict[str, list[int]] = {}
        for c, t, raw in r.messages():
            msg = TS.deserialize_cdr(raw, c.msgtype)
            if c.topic == "/tf_static":  # latched, the ZED wrapper's tree: camera 0.7 m up, right 0.12 m
                assert c.ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL
                camera, left, right, imu = msg.transforms
                assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
                    ("base_link", "zed_left_camera_frame"),
                    ("zed_left_camera_frame", "zed_left_camera_optical_frame"),
                    ("zed_left_camera_optical_frame", "zed_right_camera_optical_frame"),
                    ("zed_left_camera_frame", "zed_imu_link"),
                ]
                assert camera.transform.translation.z == pytest.approx(0.7)
                assert right.transform.translation.x == pytest.approx(0.12)
                assert imu.transform.translation.y == pytest.approx(-0.06)  # between the two cameras
                continue
            if c.topic.endswith("imu/data"):
                assert msg.header.frame_id == "zed_imu_link" and msg.orientation_covariance[0] == -1
                continue
            st = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert st == t
            stamps.setdefault(c.topic, []).append(st)
            if c.topic.endswith("compressed"):
                assert msg.format == COMPRESSED_FORMAT
                side = "left" if "/left/" in c.topic else "right"
                assert msg.header.frame_id == f"zed_{side}_camera_optical_frame"
            elif c.topic.endswith("right/camera_info"):
                assert msg.header.frame_id == "zed_right_camera_optical_frame"
                assert msg.p[3] == pytest.approx(-msg.p[0] * 0.12) and (msg.width, msg.height) == (672, 376)
            elif c.topic == "/ground_truth/odom":
                assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
                k = len(stamps[c.topic]) - 1
                p = msg.pose.pose.position
                assert [p.x, p.y, p.z] == pytest.approx(traj.T[k, :3, 3].tolist(), abs=1e-9)
                assert msg.twist.twist.linear.x == pytest.approx(1.0, abs=0.15)
    ref = stamps["/ground_truth/odom"]
    assert all(s == ref for s in stamps.values())
    assert np.allclose(np.diff(ref), 1e9 / 15, atol=1)


def test_bag_sqlite3_raw_images(tmp_path):
    run = make_farm_bag(
        DEMO_PROFILE, tmp_path / "run", storage="sqlite3", compressed=False, duration=0.2, log=lambda *_: None
    )
    assert list(run.bag.glob("*.db3"))
    with Reader(run.bag) as r:
        conns = {c.topic: c for c in r.connections}
        left = conns[f"{ZED}/left/image_rect_color"]
        assert left.msgtype == "sensor_msgs/msg/Image" and left.msgcount == 3
        _, _, raw = next(r.messages(connections=[left]))
        msg = TS.deserialize_cdr(raw, left.msgtype)
        assert (msg.encoding, msg.width, msg.height, msg.step) == ("bgra8", 672, 376, 672 * 4)
        img = msg.data.reshape(376, 672, 4)
        assert (img[:, :, 3] == 255).all() and img[:, :, :3].std() > 20
    # the same arguments again: the complete run is reused, not regenerated
    mtime = (run.root / "manifest.json").stat().st_mtime_ns
    again = make_farm_bag(
        DEMO_PROFILE, tmp_path / "run", storage="sqlite3", compressed=False, duration=0.2, log=lambda *_: None
    )
    assert (again.root / "manifest.json").stat().st_mtime_ns == mtime
    # another farm profile into the same directory is refused, naming both, and the run is kept
    with pytest.raises(ExistingRunError, match=r"a run of the farm profile 'demo'.*'vineyard'.*--force"):
        make_farm_bag(DEMO_PROFILE.parent / "vineyard.yaml", tmp_path / "run", log=lambda *_: None)
    assert (run.root / "manifest.json").stat().st_mtime_ns == mtime and list(run.bag.glob("*.db3"))


def test_ground_truth_json_consistent(small_farm):  # noqa: F811
    gt = json.loads(small_farm.ground_truth.read_text())
    profile = load_profile(DEMO_PROFILE)
    assert gt["schema"] == "osiris_ground_truth/1" and gt["frame"] == "odom" and gt["farm"] == "demo"
    lines = {ln["id"]: ln for ln in gt["lines"]}
    rows = {r["id"]: r for r in gt["rows"]}
    assert len(lines) == sum(s.lines for s in profile.sections)
    assert len(rows) == sum(s.lines - 1 for s in profile.sections)
    for p in gt["plants"]:
        ln = lines[p["line"]]
        assert p["id"] in ln["plants"] and ln["section"] == p["section"] and ln["crop"] == p["crop"]
        pts = np.array(ln["points"])
        d = np.min(np.linalg.norm(pts - np.array(p["position"][:2]), axis=1))
        assert d < 1.0  # polyline vertices every ~1 m
        assert all(a <= b for a, b in zip(p["bbox_min"], p["bbox_max"], strict=True))
    for r in gt["rows"]:
        a, b = (np.array(lines[i]["points"]) for i in r["lines"])
        spacing = profile.sections[r["section"]].lane_spacing
        gap = np.linalg.norm(a - b, axis=1)
        assert np.allclose(gap, spacing, rtol=0.05)
        assert lines[r["lines"][0]]["section"] == lines[r["lines"][1]]["section"] == r["section"]
    for sec in gt["sections"]:
        line_ids = sec["lines"]
        for lid in line_ids[1:-1]:  # interior lines belong to two rows, edge lines to one
            assert sum(lid in rows[r]["lines"] for r in sec["rows"]) == 2
        for lid in (line_ids[0], line_ids[-1]):
            assert sum(lid in rows[r]["lines"] for r in sec["rows"]) == 1
    kinds = [lane["kind"] for lane in gt["lanes"]]
    assert kinds.count("row") == len(rows) and kinds.count("headland") >= 2
    assert all(lines[p["line"]] for p in gt["posts"]) and len(gt["posts"]) >= 2 * len(lines)
    # missing plants: some slots are empty, so mean spacing exceeds the mean slot spacing
    ln = gt["lines"][0]
    xs = np.sort([gt["plants"][i]["position"][0] for i in ln["plants"]])
    assert 0.7 <= np.median(np.diff(xs)) <= 1.2


def test_generator_deterministic_for_seed():
    p = _tiny_profile()
    a, ta = generate_farm(p, seed=3)
    b, tb = generate_farm(p, seed=3)
    c, _ = generate_farm(p, seed=4)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.face_class, b.face_class)
    assert np.array_equal(a.raster.classes, b.raster.classes) and np.array_equal(ta.T, tb.T)
    assert json.dumps(a.ground_truth) == json.dumps(b.ground_truth)
    assert json.dumps(a.ground_truth) != json.dumps(c.ground_truth)


def test_trajectory_smooth_and_realistic():
    p = _tiny_profile()
    _, traj = generate_farm(p, seed=1)
    v, w = traj.velocities()
    speed = np.linalg.norm(v, axis=1)
    assert 0.55 <= speed.min() and speed.max() <= 1.1
    acc = np.abs(np.diff(speed)) * 15
    assert acc.max() < 1.0  # continuous velocity, no jumps
    assert np.abs(w[:, 2]).max() < 0.8  # U-turn yaw rate, rad/s
    heading = np.unwrap(np.arctan2(traj.T[:, 1, 0], traj.T[:, 0, 0]))
    assert abs(heading[-1] - heading[0]) == pytest.approx(np.pi, abs=0.3)  # one U-turn
    roll = np.degrees(np.arctan2(traj.T[:, 2, 1], traj.T[:, 2, 2]))
    assert 0.02 < roll.std() < 1.5 and np.abs(roll).max() < 3.0  # small vibration + gentle terrain


def test_profile_rejects_bad_input():
    with pytest.raises(ValueError, match="unknown keys"):
        profile_from_dict({"sectionz": []})
    with pytest.raises(ValueError, match="crop 'kiwi' not in crops"):
        profile_from_dict({"sections": [{"crop": "kiwi"}]})
    with pytest.raises(ValueError, match="expected float"):
        profile_from_dict({"headland_width": "wide"})
    with pytest.raises(ValueError, match=r"CropProfile.height = \[1.5, 1.0\]"):
        profile_from_dict({"crops": {"blueberry": {"height": [1.5, 1.0]}}})
    assert SectionProfile().lane_spacing == 3.0


def test_long_profile_layout_is_the_papers_farm():
    """14 rows x 250 m (full mesh generation of it is timed by scripts/bench_render.py --long)."""
    from osiris_ros.sim.layout import Ground, make_layout

    p = load_profile(DEMO_PROFILE.parent / "long.yaml")
    g = p.ground
    lay = make_layout(
        p, Ground(g.slope, g.undulation, g.undulation_wavelength, np.zeros(4)), np.random.default_rng(0)
    )
    assert len(lay.lines) == 15 and all(ln["x1"] - ln["x0"] == 250.0 for ln in lay.lines)
    per_line = len(lay.plants) / 15
    assert 250 / 1.2 * 0.85 < per_line < 250 / 0.7  # 0.7-1.2 m spacing, a few missing


def test_imu_measures_gravity_in_the_camera_frame_and_the_drive_rotation(small_farm):  # noqa: F811
    """The bag's IMU against the ground truth: its specific force, rotated into the world with the
    true orientation and averaged over the run, is the mean acceleration minus gravity (within the
    bias and noise); at rest-like moments it points up in the camera frame; the gyro integrated over
    the run gives the true rotation."""
    from scipy.spatial.transform import Rotation, Slerp

    from osiris_ros.odometry.offline import BagTopics, ground_truth, imu_rotation_from_tf, read_imu
    from osiris_ros.odometry.world import R_BASE_OPTICAL
    from osiris_ros.playback.bag_source import BagSource
    from osiris_ros.sim.farm import load_farm
    from osiris_ros.sim.imu import T_CAMERA_IMU

    with BagSource(small_farm.bag) as bag:
        stamps, poses = ground_truth(bag, "/ground_truth/odom")
        imu = read_imu(bag, BagTopics().imu)
        assert imu_rotation_from_tf(bag, BagTopics()) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    farm = load_farm(small_farm.farm_dir)
    g = farm.T_odom_farm[:3, :3] @ [0.0, 0.0, -9.80665]  # gravity in odom (odom = the first base pose)
    T_optical_camera = np.block([[R_BASE_OPTICAL.T, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
    T_base_imu = farm.T_base_camera @ T_optical_camera @ T_CAMERA_IMU
    T_wi = np.array(poses) @ T_base_imu
    t = np.array([s[0] for s in imu])
    f = np.array([s[1] for s in imu])
    w = np.array([s[2] for s in imu])
    assert np.all((t >= stamps[0]) & (t <= stamps[-1])) and np.allclose(np.diff(t), 5e6, atol=1)
    R_wi = Slerp(stamps * 1e-9, Rotation.from_matrix(T_wi[:, :3, :3]))(t * 1e-9)
    # the mean of R_wi f over the run = (v_end - v_start) / T - g (the velocities from the positions)
    p, ts = T_wi[:, :3, 3], stamps * 1e-9
    v0, v1 = (p[1] - p[0]) / (ts[1] - ts[0]), (p[-1] - p[-2]) / (ts[-1] - ts[-2])
    mean_f = R_wi.apply(f).mean(axis=0)
    expected = (v1 - v0) / (ts[-1] - ts[0]) - g
    assert np.linalg.norm(mean_f - expected) < 0.1  # bias 0.02 m/s^2 rms per axis, noise 0.001 on the mean
    # gravity in the camera frame at a frame k: the force of the 0.93 s around it, each sample rotated into
    # the IMU frame at k, hat-weighted, less the hat-weighted acceleration (second difference of the
    # positions): the true up within the noise and the bias (0.12 deg)
    R_ci = R_BASE_OPTICAL.T @ T_CAMERA_IMU[:3, :3]
    up_cam = []
    for k in (10, 20, 30):
        h = ts[k + 7] - ts[k]
        hat = np.clip(1.0 - np.abs(t * 1e-9 - ts[k]) / h, 0.0, None)
        R_k = Rotation.from_matrix(T_wi[k, :3, :3])
        m = (hat[:, None] * (R_k.inv() * R_wi).apply(f)).sum(axis=0) / hat.sum()
        D = (p[k + 7] - 2 * p[k] + p[k - 7]) / h**2
        fc = R_ci @ (m - R_k.inv().apply(D))
        true_up = (poses[k] @ farm.T_base_camera)[:3, :3].T @ (-g / 9.80665)
        up_cam.append(np.degrees(np.arccos(np.clip(fc @ true_up / np.linalg.norm(fc), -1, 1))))
    assert max(up_cam) < 0.3, up_cam
    # the gyro integrated from the first to the last frame: the true rotation (bias 0.1 deg/s x 3 s)
    R = Rotation.identity()
    for k in range(len(t) - 1):
        R = R * Rotation.from_rotvec(w[k] * (t[k + 1] - t[k]) * 1e-9)
    true = Rotation.from_matrix(T_wi[0, :3, :3].T @ T_wi[-1, :3, :3])
    err = np.degrees((true.inv() * R).magnitude())
    assert err < 0.6 and np.degrees(true.magnitude()) > 0.3 * err
