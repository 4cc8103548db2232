"""Segmentation figures: per-class IoU of each backend on rendered farm styles, against the truth.

A style is a farm profile (and optionally texture shapes, ``sim.textures.TextureVariant``) rendered
like a bag at VGA: the ZED 2i camera on the profile's own drive, sensor noise, JPEG at the profile's
quality. The ``vegetation`` backend gets the product's SGBM depth of the stereo pair (as depth_node
would publish it), so its geometry is judged on real stereo, not on perfect depth. The baseline of
issue 8 is excess green + Otsu alone (``vegetation.otsu_vegetation``), scored on plant vs not-plant.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from osiris_ros.perception.segmentation.base import SegmentationInput, Segmenter
from osiris_ros.perception.segmentation.metrics import confusion, iou_table
from osiris_ros.perception.segmentation.vegetation import otsu_vegetation
from osiris_ros.perception.stereo_depth import StereoDepth
from osiris_ros.semantics import CLASS_BY_NAME, CLASSES
from osiris_ros.sim import textures
from osiris_ros.sim.camera import StereoCamera
from osiris_ros.sim.farm import generate_farm
from osiris_ros.sim.profile import load_profile
from osiris_ros.sim.renderer import StereoRenderer

PLANT_IDS = (CLASS_BY_NAME["plant"].id, CLASS_BY_NAME["fruit"].id)


@dataclass(frozen=True)
class StyleFrame:
    camera: StereoCamera
    left: np.ndarray  # BGR uint8, JPEG round-tripped
    depth: np.ndarray  # SGBM z-depth (NaN unknown)
    labels: np.ndarray  # ground-truth class ids


def style_frames(
    profile_path: str | Path,
    frames: int,
    variant: textures.TextureVariant | None = None,
    resolution: str = "vga",
    seed: int | None = None,
) -> Iterator[StyleFrame]:
    """``frames`` keyframe-like views evenly spaced along the profile's drive."""
    profile = load_profile(profile_path)
    camera = StereoCamera.zed2i(resolution)
    seed = profile.seed if seed is None else seed
    farm, traj = generate_farm(replace(profile, seed=seed), seed, camera)
    renderer = StereoRenderer(farm, camera, nthreads=1, noise=profile.camera.noise, seed=seed)
    if variant is not None:
        renderer.atlas = textures.build_atlas(seed, variant=variant)
    stereo = StereoDepth(camera.fx, camera.baseline)
    quality = [cv2.IMWRITE_JPEG_QUALITY, profile.camera.jpeg_quality]
    n = min(len(traj.times), int(round(profile.camera.duration * profile.camera.fps)))
    try:
        for k in np.linspace(0, n - 1, frames).astype(int):
            f = renderer.render(traj.T[k] @ farm.T_base_camera)
            left, right = (
                cv2.imdecode(cv2.imencode(".jpg", im, quality)[1], cv2.IMREAD_COLOR)
                for im in (f.left, f.right)
            )
            yield StyleFrame(camera, left, stereo.depth(left, right), f.labels)
    finally:
        renderer.pool.shutdown()


def evaluate(segmenters: dict[str, Segmenter], frames: list[StyleFrame]) -> dict:
    """Per backend: IoU table (per class and group), ms per frame; plus the ExG + Otsu baseline."""
    names = [c.name for c in CLASSES]
    n = len(names)
    out: dict = {}
    for name, seg in segmenters.items():
        c = np.zeros((n, n), np.int64)
        t = 0.0
        binary = np.zeros((2, 2), np.int64)
        for fr in frames:
            t0 = time.perf_counter()
            pred = seg.segment(SegmentationInput(fr.camera, fr.left, fr.depth))
            t += time.perf_counter() - t0
            c += confusion(pred, fr.labels, n)
            binary += confusion(np.isin(pred, PLANT_IDS), np.isin(fr.labels, PLANT_IDS), 2)
        out[name] = {
            "iou": iou_table(c, names),
            "plant_vs_rest_iou": iou_table(binary, ["rest", "plant"])["plant"],
            "ms_per_frame": round(1000 * t / max(len(frames), 1), 1),
        }
    binary = np.zeros((2, 2), np.int64)
    for fr in frames:
        binary += confusion(otsu_vegetation(fr.left), np.isin(fr.labels, PLANT_IDS), 2)
    out["exg_otsu"] = {"plant_vs_rest_iou": iou_table(binary, ["rest", "plant"])["plant"]}
    return out


# --- the segmentation part of scripts/eval_perception.py and scripts/bench_perception.py -------------

STYLES = {
    # name: (profile, texture shapes: None = the generator's default, "held_out" = HELD_OUT_TEXTURES)
    "demo": ("config/farms/demo.yaml", None),
    "unseen_style": ("config/farms/unseen_style.yaml", "held_out"),
}


def segmenters_for(backends: list[str], threads: int = 1) -> dict[str, Segmenter]:
    from osiris_ros.perception.segmentation import SegmentationConfig, make_segmenter

    return {b: make_segmenter(SegmentationConfig(backend=b, threads=threads))[0] for b in backends}


def eval_styles(root: Path, backends: list[str], frames: int, styles: list[str], log=print) -> dict:
    """Per style: IoU tables of ``backends`` and of the ExG + Otsu baseline on ``frames`` VGA views."""
    from osiris_ros.perception.segmentation.training_data import HELD_OUT_TEXTURES

    segs = segmenters_for(backends)
    out = {}
    for style in styles:
        profile, variant = STYLES[style]
        views = list(style_frames(root / profile, frames, HELD_OUT_TEXTURES if variant else None))
        out[style] = r = evaluate(segs, views)
        for b in backends:
            iou = r[b]["iou"]
            log(
                f"segmentation {style} {b}: plant {iou['group:plant']}, ground {iou['group:ground']}, "
                f"sky {iou['sky']}; plant-vs-rest {r[b]['plant_vs_rest_iou']} (ExG+Otsu "
                f"{r['exg_otsu']['plant_vs_rest_iou']}); {r[b]['ms_per_frame']} ms",
                flush=True,
            )
    return out


def segmentation_benchmarks(
    camera, threads: int = 1, grounded_models: dict[str, str] | None = None
) -> dict[str, object]:
    """``name -> fn(image, depth)`` of every product backend, to be timed per keyframe.

    ``grounded`` only with the user's models (``grounded_models``: grounding_model, sam_encoder,
    sam_decoder paths); ``ground_truth`` renders a simulated farm and is left out."""
    from osiris_ros.perception.segmentation import SegmentationConfig, make_segmenter

    configs = {
        "learned": SegmentationConfig(backend="learned", threads=threads),
        "vegetation": SegmentationConfig(backend="vegetation", threads=threads),
    }
    if grounded_models:
        configs["grounded"] = SegmentationConfig(backend="grounded", threads=threads, **grounded_models)
    out = {}
    for name, config in configs.items():
        seg = make_segmenter(config)[0]
        out[f"segmentation/{name}"] = lambda image, depth, seg=seg: seg.segment(
            SegmentationInput(camera, image, depth)
        )
    return out


def add_arguments(parser) -> None:
    """The segmentation options of ``scripts/eval_perception.py``."""
    parser.add_argument("--segmentation", nargs="*", default=None, choices=("learned", "vegetation"),
                        help="segmentation backends to score on rendered styles (none given: both)")
    parser.add_argument("--styles", nargs="+", default=list(STYLES), choices=list(STYLES),
                        help="farm styles: demo (the generator's default look), unseen_style (held out)")
    parser.add_argument("--style-frames", type=int, default=8, help="VGA views per style")


def run(args, root: Path, log=print) -> dict | None:
    """``summary["segmentation"]`` of ``scripts/eval_perception.py`` (None if not asked for)."""
    if args.segmentation is None:
        return None
    backends = args.segmentation or ["learned", "vegetation"]
    return eval_styles(root, backends, args.style_frames, args.styles, log)
