"""Plane-sweep multi-view depth (perception/multiview_depth.py): a textured plane rendered at known
depth from known poses of a forward-moving camera; the stereo fill; depth_node wiring it over DDS."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from osiris_ros.perception.multiview_depth import (
    MultiViewDepth,
    MultiViewDepthConfig,
    SweepResult,
    fuse_with_stereo,
    stereo_sigma,
)

W, H, F, BASELINE = 320, 240, 250.0, 0.12
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
CELL = 0.02  # m per texture pixel
FLAT = (slice(180, 240), slice(160, 240))  # texture rows / cols of the plane left untextured (grey 128)


def _texture(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur((rng.random((600, 600)) * 255).astype(np.float32), (0, 0), 1.0)
    return cv2.normalize(tex, None, 20, 235, cv2.NORM_MINMAX)


def _camera(forward: float, right: bool = False) -> np.ndarray:
    """T_world_cam of an optical frame looking along world z, ``forward`` metres along it."""
    T = np.eye(4)  # noqa: N806
    T[2, 3] = forward
    T[0, 3] = BASELINE if right else 0.0
    return T


def _render(T_world_cam: np.ndarray, plane_z: float, texture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
    """Grey image and z-depth of the plane z_world = plane_z (textured, texture centred on the axis)."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(xs - K[0, 2]) / F, (ys - K[1, 2]) / F, np.ones_like(xs)], -1)
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]  # noqa: N806
    d = rays @ R.T
    s = (plane_z - o[2]) / d[..., 2]
    p = o + s[..., None] * d
    u = (p[..., 0] / CELL + texture.shape[1] / 2).astype(np.float32)
    v = (p[..., 1] / CELL + texture.shape[0] / 2).astype(np.float32)
    image = cv2.remap(texture, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return np.clip(image, 0, 255).astype(np.uint8), (s * rays[..., 2] * 1.0).astype(np.float32)


def _sequence(plane_z: float, steps: int = 3, step_m: float = 0.4):
    texture = _texture()
    texture[FLAT] = 128.0
    frames = []
    for k in range(steps):
        T = _camera(k * step_m)  # noqa: N806
        left, depth = _render(T, plane_z, texture)
        right, _ = _render(_camera(k * step_m, right=True), plane_z, texture)
        frames.append((left, right, T, depth))
    return frames


def _flat_pixels(plane_z: float, forward: float) -> np.ndarray:
    """Reference pixels that see the untextured patch (with a window's margin inside it)."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    z = plane_z - forward
    tu, tv = (xs - K[0, 2]) / F * z / CELL + 300, (ys - K[1, 2]) / F * z / CELL + 300
    m = 4 * z / (F * CELL)  # 4 image px in texture px
    return ((tv > FLAT[0].start + m) & (tv < FLAT[0].stop - m)
            & (tu > FLAT[1].start + m) & (tu < FLAT[1].stop - m))


@pytest.mark.parametrize("with_right", [False, True])
def test_sweep_recovers_a_far_plane_and_leaves_flat_and_epipole_pixels_unknown(with_right: bool) -> None:
    """A textured plane 6 m ahead, keyframes 0.4 m apart moving straight at it: the sweep of the
    third against the first two (at the sweep's half resolution) gives the plane's depth within 3 %
    on most textured pixels away from the epipole (the principal point), within twice its expected
    error on most, hardly any off by more than 10 %; pixels within 20 px of
    the epipole (< min_parallax_px of image motion over the band) and on the untextured patch are
    unknown."""
    plane_z = 6.0 + 0.8
    frames = _sequence(plane_z)
    mv = MultiViewDepth(K, W, H, MultiViewDepthConfig(views=2), baseline=BASELINE)
    for left, _right, T, _ in frames[:2]:
        mv.add(left, T)
    left, right, T, truth = frames[2]  # noqa: N806
    result = mv.compute(left, T, right if with_right else None)
    assert result.views == 2 and result.depth.shape == (H, W) and result.depth.dtype == np.float32
    z = result.depth
    ys, xs = np.mgrid[0:H, 0:W]
    r = np.hypot(xs - K[0, 2], ys - K[1, 2])
    flat = _flat_pixels(plane_z, 0.8)
    assert flat.sum() > 500
    textured = (r > 60) & ~cv2.dilate(flat.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    textured[:6] = textured[-6:] = False
    textured[:, :6] = textured[:, -6:] = False
    known = np.isfinite(z)
    rel = np.abs(z - truth) / truth
    assert np.isclose(truth[H // 2, W // 2], 6.0)
    assert known[textured].mean() > 0.6
    assert np.mean(rel[textured & known] < 0.03) > 0.9
    assert np.mean(np.abs(z - truth)[known] < 2 * result.sigma[known]) > 0.9
    assert np.mean(rel[known] < 0.1) > 0.995
    assert not known[r < 20].any()
    assert not known[flat].any()
    assert np.all(result.sigma[known] > 0) and np.isnan(result.sigma[~known]).all()


def test_no_previous_keyframe_means_no_depth_and_the_stage_holds_its_views() -> None:
    frames = _sequence(6.8)
    mv = MultiViewDepth(K, W, H, MultiViewDepthConfig(views=2, min_baseline=0.3))
    left, _, T, _ = frames[0]  # noqa: N806
    first = mv.process(left, T)
    assert first.views == 0 and np.isnan(first.depth).all()
    second = mv.process(frames[1][0], frames[1][2])
    assert second.views == 1 and np.isfinite(second.depth).any()
    # the same pose again: 0 m from every held view (< min_baseline), nothing to sweep against
    assert mv.compute(frames[1][0], frames[1][2]).views == 1
    mv.add(frames[1][0], frames[1][2])
    assert mv.compute(frames[1][0], frames[1][2]).views == 1
    mv.reset()
    assert mv.compute(frames[2][0], frames[2][2]).views == 0
    with pytest.raises(ValueError, match="expected 320x240"):
        mv.add(np.zeros((10, 10), np.uint8), T)
    with pytest.raises(ValueError, match="window"):
        MultiViewDepthConfig(window=4)


def test_fuse_keeps_better_stereo_fills_the_rest_and_respects_near_occluders() -> None:
    """Stereo known and finer (near) stays; unknown or coarser stereo takes the sweep; a swept pixel
    next to a stereo pixel much nearer (the silhouette of a near surface) stays unknown."""
    cfg = MultiViewDepthConfig()
    stereo = np.full((20, 40), np.nan, np.float32)
    stereo[:, :10] = 2.0  # near surface, stereo error 4 * 0.25 / (250 * 0.12) = 0.03 m
    stereo[:, 30:] = 7.0  # far stereo, error 1.6 m
    sweep = SweepResult(np.full((20, 40), 6.0, np.float32), np.full((20, 40), 0.2, np.float32), 2)
    sweep.depth[:, 35:] = np.nan
    err = stereo_sigma(stereo, F, BASELINE, 0.25)
    assert np.isclose(err[0, 0], 4 * 0.25 / (F * BASELINE))
    out = fuse_with_stereo(stereo, err, sweep, cfg, radius_px=3)
    assert np.all(out[:, :10] == 2.0)  # finer stereo kept
    assert np.isnan(out[:, 10:13]).all()  # within 3 px of the near surface: not filled
    assert np.all(out[:, 13:35] == 6.0)  # unknown and coarser stereo filled
    assert np.all(out[:, 35:] == 7.0)  # no sweep: stereo kept


@pytest.mark.timeout(180)
def test_depth_node_fills_far_depth_from_previous_keyframes_over_dds(ros_context, spawn_node) -> None:
    """depth_node, sgbm with ``multiview.enabled``, joins the keyframe pose to the stereo pair: a
    textured plane 9 m ahead is beyond SGBM's range (its expected error there exceeds 0.6 m), so the
    first keyframe's depth is unknown; after two keyframes 0.4 m apart the third's is filled at the
    plane's depth on a large part of the image."""
    from test_faults_keyframes import stereo_feeder
    from test_graph_nodes import spin_until

    from msg_adapters.camera_info import CameraModel
    from msg_adapters.images import image_to_numpy
    from msg_adapters.poses import matrix_to_pose_stamped

    proc = spawn_node("osiris_ros.nodes.depth_node", ["--ros-args", "-p", "backend:=sgbm",
                                                      "-p", "multiview.enabled:=true"])
    f = stereo_feeder(ros_context, proc)
    P_right = np.hstack([K, [[-F * BASELINE], [0], [0]]])  # noqa: N806
    f.info("info_l", CameraModel(W, H, K, np.hstack([K, np.zeros((3, 1))])), 10**9)
    f.info("info_r", CameraModel(W, H, K, P_right), 10**9)
    frames = _sequence(9.8)
    for k, (left, right, T, _) in enumerate(frames, start=1):  # noqa: N806
        stamp = k * 10**9
        f.image("left", left, "mono8", stamp)
        f.image("right", right, "mono8", stamp)
        f.pubs["pose"].publish(matrix_to_pose_stamped(T, stamp, "odom"))
        spin_until(f.ex, lambda k=k: len(f.got) >= k, 60, f"depth of keyframe {k}")
    first, third = (image_to_numpy(f.got[i]) for i in (0, 2))
    truth = frames[2][3]
    assert np.isnan(first).all()
    known = np.isfinite(third)
    assert known.mean() > 0.3
    assert np.mean(np.abs(third[known] - truth[known]) / truth[known] < 0.05) > 0.85
    assert "sgbm + multi-view sweep" in proc.log() and proc.poll() is None
    f.node.destroy_node()
