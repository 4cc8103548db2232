"""SGBM stereo depth against the real Middlebury 2014 'Motorcycle' structured-light ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig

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
