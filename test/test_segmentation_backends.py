"""Segmentation backends without DDS: RANSAC ground plane, excess green + Otsu, the learned U-Net on a
rendered frame, segment_images.py on a folder, and the training script for a few steps (CI)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401

from osiris_ros.perception.segmentation import SegmentationConfig, SegmentationInput, make_segmenter
from osiris_ros.perception.segmentation.metrics import confusion, iou_table
from osiris_ros.perception.segmentation.vegetation import fit_ground_plane, otsu_vegetation
from osiris_ros.semantics import CLASSES
from osiris_ros.sim.farm import load_farm, load_trajectory
from osiris_ros.sim.renderer import StereoRenderer

ROOT = Path(__file__).resolve().parents[1]
NAMES = [c.name for c in CLASSES]


def _script_main(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module.main


def test_ransac_ground_plane_recovers_a_tilted_plane_among_outliers():
    rng = np.random.default_rng(0)
    n_true = np.array([0.0, -np.cos(0.2), -np.sin(0.2)])  # camera pitched down 0.2 rad, 0.7 m up
    xz = rng.uniform([-3, 1], [3, 12], (3000, 2))
    # points on n.x + 0.7 = 0: solve y from x, z
    y = -(0.7 + n_true[2] * xz[:, 1]) / n_true[1]
    ground = np.stack([xz[:, 0], y, xz[:, 1]], 1) + rng.normal(0, 0.01, (3000, 3))
    bushes = rng.uniform([-3, -1, 2], [3, 0.5, 10], (1500, 3))
    n, d = fit_ground_plane(np.concatenate([ground, bushes]), rng)
    assert np.degrees(np.arccos(n @ n_true)) < 1.0 and d == pytest.approx(0.7, abs=0.02)
    assert fit_ground_plane(bushes[:20], rng) is None


def test_excess_green_otsu_splits_leaves_from_soil_and_keeps_bare_soil_whole():
    img = np.zeros((40, 40, 3), np.uint8)
    img[:, :20] = (40, 120, 50)  # BGR green leaves
    img[:, 20:] = (60, 90, 130)  # brown soil
    veg = otsu_vegetation(img)
    assert veg[:, :20].all() and not veg[:, 20:].any()
    soil = np.full((40, 40, 3), (60, 90, 130), np.uint8)
    soil[::2] = (70, 100, 140)
    assert not otsu_vegetation(soil).any()


@pytest.fixture(scope="module")
def rendered(small_farm):  # noqa: F811
    farm = load_farm(small_farm.farm_dir)
    traj = load_trajectory(small_farm.farm_dir)
    renderer = StereoRenderer(farm, nthreads=1)
    f = renderer.render(traj.T[20] @ farm.T_base_camera)
    renderer.pool.shutdown()
    return farm.camera, f


def test_learned_backend_on_a_rendered_keyframe(rendered):
    camera, f = rendered
    seg, table = make_segmenter(SegmentationConfig(backend="learned"))
    labels = seg.segment(SegmentationInput(camera, f.left))
    assert labels.shape == f.labels.shape and labels.dtype == np.uint8
    iou = iou_table(confusion(labels, f.labels, len(NAMES)), NAMES)
    assert iou["group:plant"] >= 0.8 and iou["group:ground"] >= 0.8, iou
    # prompts decide what is output: only plants asked for -> everything else is 0
    only, _ = make_segmenter(
        SegmentationConfig(backend="learned", prompts=("grapevine",), produce=(), traversable=())
    )
    lab2 = only.segment(SegmentationInput(camera, f.left))
    assert set(np.unique(lab2)) <= {0, 3} and np.array_equal(lab2 == 3, labels == 3)
    with pytest.raises(ValueError, match="expected a .H, W, 3. uint8 BGR image"):
        seg.segment(SegmentationInput(camera, f.depth))


def test_segment_images_writes_ids_and_overlays(rendered, tmp_path):
    main = _script_main("segment_images")
    camera, f = rendered
    (tmp_path / "in").mkdir()
    cv2.imwrite(str(tmp_path / "in" / "row1.jpg"), f.left)
    cv2.imwrite(str(tmp_path / "in" / "row2.png"), cv2.resize(f.left, (320, 240)))
    (tmp_path / "in" / "notes.txt").write_text("not an image")
    for backend in ("learned", "vegetation"):
        out = tmp_path / backend
        assert main(["--images", str(tmp_path / "in"), "--out", str(out), "--backend", backend]) == 0
        ids = cv2.imread(str(out / "row1.png"), cv2.IMREAD_UNCHANGED)
        assert ids.shape == f.labels.shape and ids.dtype == np.uint8
        assert cv2.imread(str(out / "row2.png"), cv2.IMREAD_UNCHANGED).shape == (240, 320)
        assert (out / "row1_overlay.jpg").is_file() and not (out / "notes.png").exists()
        plant = iou_table(confusion(np.isin(ids, (3, 4)), np.isin(f.labels, (3, 4)), 2), ["rest", "plant"])
        assert plant["plant"] >= (0.8 if backend == "learned" else 0.6), (backend, plant)
    assert main(["--images", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2


def test_training_script_runs_a_few_steps(tmp_path):
    main = _script_main("train_segmentation")
    out = tmp_path / "m.onnx"
    assert (
        main(
            [
                "--farms",
                "1",
                "--views",
                "2",
                "--val-farms",
                "1",
                "--steps",
                "2",
                "--batch",
                "2",
                "--out",
                str(out),
                "--data",
                str(tmp_path / "data"),
            ]
        )
        == 0
    )
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["training"]["steps"] == 2 and card["classes"] == NAMES
    seg, _ = make_segmenter(SegmentationConfig(backend="learned", model=str(out)))
    img = np.zeros((100, 160, 3), np.uint8)
    assert seg.segment(SegmentationInput(None, img)).shape == (100, 160)
