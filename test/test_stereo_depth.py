"""SGBM stereo depth: the real Middlebury 2014 'Motorcycle' structured-light ground truth, silhouettes of a
random-dot pair, plant pixels of a rendered farm."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig, _ordering_error

# Calibration of the down-sampled pair (SOURCE.txt): f [px], baseline [m], doffs [px].
F, BASELINE, DOFFS = 994.978, 0.193001, 31.086


def test_sgbm_depth_matches_structured_light_truth(real_data) -> None:
    d = real_data / "middlebury_motorcycle_skimage"
    left, right = cv2.imread(str(d / "motorcycle_left.png")), cv2.imread(str(d / "motorcycle_right.png"))
    disp_gt = np.load(d / "motorcycle_disp.npz")["arr_0"]
    known = np.isfinite(disp_gt)
    z_gt = np.where(known, F * BASELINE / (disp_gt + DOFFS), np.nan)

    stereo = StereoDepth(F, BASELINE, StereoDepthConfig(min_depth=1.0, max_depth=10.0), doffs=DOFFS)
    z = stereo.depth(left, right)

    assert z.dtype == np.float32 and z.shape == disp_gt.shape
    valid = np.isfinite(z) & known
    rel = np.abs(z[valid] - z_gt[valid]) / z_gt[valid]
    assert valid.sum() / known.sum() > 0.7
    assert np.median(rel) < 0.01
    assert np.mean(rel < 0.05) > 0.85


def test_depth_beyond_range_is_unknown() -> None:
    rng = np.random.default_rng(0)
    left = (rng.random((120, 200)) * 255).astype(np.uint8)
    right = np.roll(left, -4, axis=1)  # 4 px disparity everywhere -> 0.6*500/4 = 75 m: beyond 10 m
    z = StereoDepth(500.0, 0.12, StereoDepthConfig(max_depth=10.0)).depth(left, right)
    assert np.isnan(z).all()


def test_bad_inputs_are_named() -> None:
    with pytest.raises(ValueError, match="baseline"):
        StereoDepth(500.0, 0.0)
    with pytest.raises(ValueError, match="differ in size"):
        StereoDepth(500.0, 0.12).depth(np.zeros((10, 10), np.uint8), np.zeros((10, 12), np.uint8))


def _random_dots(shape: tuple[int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dots = (rng.random((shape[0] // 2, shape[1] // 2)) * 255).astype(np.uint8)
    return cv2.resize(dots, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)


@pytest.mark.parametrize("lr_check", ["ordering", "mirrored"])
def test_silhouette_pixels_never_take_the_other_surface_depth(lr_check: str) -> None:
    """Random-dot pair: a near square (24 px disparity) before a far plane (8 px). No pixel may get a
    depth between the two surfaces or the wrong one: the square's within 3 % of its depth, the
    plane's within half a pixel of its disparity (its pixels at the far side of the occluded band,
    kept, are up to 0.4 px off: the matching window there holds part of the band); the occluded band
    and the silhouette are unknown; confidence is 0 exactly where depth is unknown. Either left-right
    check."""
    h, w, x0, x1, y0, y1 = 160, 320, 140, 220, 40, 120
    far, near = _random_dots((h, w), 1), _random_dots((h, w), 2)
    d_far, d_near = 8, 24
    left = far.copy()
    left[y0:y1, x0:x1] = near[y0:y1, x0:x1]
    right = np.roll(far, -d_far, axis=1)
    right[y0:y1, x0 - d_near:x1 - d_near] = near[y0:y1, x0:x1]
    fx, baseline = 400.0, 0.1
    config = StereoDepthConfig(min_depth=1.0, max_depth=10.0, lr_check=lr_check)
    result = StereoDepth(fx, baseline, config).compute(left, right)
    z, conf = result.depth, result.confidence
    z_near = fx * baseline / d_near
    square = np.zeros((h, w), bool)
    square[y0:y1, x0:x1] = True
    known = np.isfinite(z)
    assert np.all(np.abs(z[known & square] - z_near) < 0.03 * z_near)
    background = np.zeros((h, w), bool)
    background[4:-4, d_far + 8:-4] = True  # not the image border (no match in the right view)
    background &= known & ~square
    assert np.all(np.abs(result.disparity[background] - d_far) <= 0.5)
    assert known[y0 + 10:y1 - 10, x0 + 10:x1 - 10].mean() > 0.95  # the square's interior is kept
    assert known[10:-10, 250:310].mean() > 0.95  # and so is the far plane's
    # the occluded band, but for its first two columns: beside the visible plane, they may keep the
    # plane's disparity (which is theirs: occluded in the right view only), within the bound above
    occluded = (slice(y0 + 5, y1 - 5), slice(x0 - (d_near - d_far) + 2, x0))
    assert not known[occluded].any()
    assert not known[y0 + 5:y1 - 5, x1 - 1:x1 + 1].any()  # the right silhouette itself
    assert np.all(conf[~known] == 0) and np.all((conf[known] > 0) & (conf[known] <= 1))


def test_holes_mark_their_nearer_side() -> None:
    """Along a row: a near run (20 px) beside a hole beyond which a far one (5 px) lies is a
    silhouette at its border, the far run's border is not (a far plant seen through a gap keeps its
    pixels up to the occlusion); a hole inside one surface marks nothing; runs facing the image
    border are marked there."""
    from osiris_ros.perception.stereo_depth import _hole_borders

    nan = np.nan
    row = np.array([nan, 5, 5, 5, 5, 5, nan, nan, 20, 20, 20, 20, 20, 20, nan, 20, 20, 20, 20, 20, 20,
                    nan, nan, 5, 5, 5, 5, 5, nan], np.float32)
    rows = np.tile(row, (11, 1))
    rows[0] = rows[-1] = np.nan  # the columns' runs reach the top and bottom borders
    marked = _hole_borders(rows)
    assert np.flatnonzero(marked[5]).tolist() == [1, 8, 20, 27]
    assert marked[1].sum() == marked[-2].sum() == 22  # every known pixel faces the border above/below


def test_ordering_check_finds_the_pixels_a_nearer_surface_hides() -> None:
    """One row: background at 4 px, a near patch at 10 px on x = 20..29 (lands on 10..19 in the right
    image). Background pixels x = 15..19 land on 11..15, right of where the patch starts: hidden
    by 1..5 px; the rest are visible (0); disparities leading out of the image or unknown are NaN."""
    disp = np.full((1, 40), 4.0, np.float32)
    disp[0, 20:30] = 10.0
    disp[0, 35] = np.nan
    err = _ordering_error(disp)[0]
    assert np.isnan(err[:4]).all() and np.isnan(err[35])
    assert np.allclose(err[15:20], [1, 2, 3, 4, 5])  # (x - 4) - (20 - 10)
    assert np.allclose(err[4:15], 0) and np.allclose(err[20:35], 0) and np.allclose(err[36:], 0)


def test_a_surface_nearer_than_min_depth_is_unknown_not_wrong() -> None:
    """ZED 2i VGA geometry: a random-dot square at 0.37-0.59 m (56-90 px), nearer than the default
    min_depth (0.7 m, 48 px searched), before a plane at 4.2 m. Out of the search range, it is
    unknown (no depth within its range; at most 0.1 % of its pixels, where the plane's disparity
    bleeds over its top edge into the unmatched square, take the plane's); at 0.83 m (40 px) it is
    found."""
    h, w, fx, baseline = 376, 672, 277.0, 0.12
    y0, y1, x0, x1 = 100, 280, 250, 450
    square = np.zeros((h, w), bool)
    square[y0:y1, x0:x1] = True
    far, near = _random_dots((h, w), 3), _random_dots((h, w), 4)
    stereo = StereoDepth(fx, baseline)
    assert stereo.num_disp == 48
    for d_near in (40, 56, 70, 90):
        left = np.where(square, near, far)
        right = np.where(np.roll(square, -d_near, axis=1), np.roll(near, -d_near, axis=1),
                         np.roll(far, -8, axis=1))
        z = stereo.depth(left, right)[y0 + 5:y1 - 5, x0 + 5:x1 - 5]
        if d_near <= stereo.num_disp:
            assert np.isfinite(z).mean() > 0.95
            assert abs(np.nanmedian(z) - fx * baseline / d_near) < 0.01
        else:
            disp = stereo.compute(left, right).disparity[y0 + 5:y1 - 5, x0 + 5:x1 - 5]
            assert np.isfinite(z).mean() < 0.001
            assert np.all(np.abs(disp[np.isfinite(disp)] - 8) <= 0.5)  # the plane's, if any


def test_plant_pixels_keep_their_depth_on_a_rendered_farm(small_farm) -> None:  # noqa: F811
    """Perfect semantics, SGBM depth: plant pixels (true labels) whose depth is > 0.3 m off are the
    labels a fusion throws off the plants; the checks keep them rare."""
    from osiris_ros.eval.depth import DepthErrors, depth_errors, depth_figures
    from osiris_ros.perception.depth_data import bag_stereo_keyframes, render_truth
    from osiris_ros.semantics import PRODUCE_IDS

    camera, frames = bag_stereo_keyframes(small_farm.bag, every_m=0.6, limit=3)
    stereo = StereoDepth(camera.fx, camera.baseline)
    errors = []
    for k in frames:
        truth, labels = render_truth(small_farm.farm_dir, camera, k)
        errors.append(depth_errors(stereo.depth(k.left, k.right), truth, labels, PRODUCE_IDS, 10.0))
    fig = depth_figures(DepthErrors.concatenate(errors), 0.3)
    assert len(errors) == 3
    assert fig.abs_rel_median < 0.02 and fig.bad_delta < 0.02
    assert fig.plant_off < 0.02 and fig.plant_coverage > 0.6 and fig.coverage > 0.6


def test_a_far_plant_seen_through_a_gap_keeps_its_depth() -> None:
    """ZED 2i VGA geometry (f 277 px, B 0.12 m): a far patch at 8.3 m (4 px) seen through a 60 x 24 px
    gap of a near occluder at 1.66 m (20 px), as the far planting lines are seen through the near
    line. The checks must keep it: the speckle filter (a mismatch blob is a few matching windows big,
    not a far patch of hundreds of pixels) and the range cap (expected error 0.5 m at 8.3 m)."""
    h, w, fx, baseline = 376, 672, 277.0, 0.12
    d_far, d_near = 4, 20
    y0, y1, x0, x1 = 170, 194, 300, 360
    far, near = _random_dots((h, w), 3), _random_dots((h, w), 4)
    gap = np.zeros((h, w), bool)
    gap[y0:y1, x0:x1] = True
    left = np.where(gap, far, near)
    right = np.where(np.roll(gap, -d_near, axis=1), np.roll(far, -d_far, axis=1),
                     np.roll(near, -d_near, axis=1))
    z = StereoDepth(fx, baseline).depth(left, right)
    seen = z[y0 + 3:y1 - 3, x0 + 3:x1 - (d_near - d_far) - 3]  # in both views (the right one sees less)
    z_far = fx * baseline / d_far
    assert np.isfinite(seen).mean() > 0.8
    assert abs(np.nanmedian(seen) - z_far) < 0.03 * z_far
