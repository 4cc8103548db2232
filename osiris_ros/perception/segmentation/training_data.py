"""Domain-randomised training images for the learned segmenter: generator farms rendered small.

Every farm is drawn at random (crop shapes and sizes, leaf / fruit colours, posts, path width,
slope, sun azimuth / elevation / ambient light, texture shapes via ``sim.textures.TextureVariant``),
and each image from a random camera (height, pitch, roll, yaw off the lane, focal length, lateral
offset in the lane) at the network's input size, so rendering stays cheap. :func:`augment` then
randomises the photometry as a camera would (exposure, white balance, gamma, per-class colour
shifts, blur, noise, JPEG). This is domain randomisation (Tobin et al., IROS 2017): a network that
sees enough variation in simulation treats a real farm as one more variation. The depth network's
data step (``perception/depth_data.random_farm_pairs``) renders stereo pairs of the same random farms
(:func:`render_random_views`) and gives both views of a pair one :class:`Photometry`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from osiris_ros.semantics import CLASS_BY_NAME
from osiris_ros.sim import textures
from osiris_ros.sim.camera import StereoCamera, T_base_camera
from osiris_ros.sim.farm import generate_farm
from osiris_ros.sim.profile import (
    CropProfile,
    FarmProfile,
    FruitProfile,
    GroundProfile,
    SectionProfile,
    SunProfile,
    TrajectoryProfile,
)
from osiris_ros.sim.renderer import StereoFrame, StereoRenderer

PLANT_ID, FRUIT_ID, POST_ID = (CLASS_BY_NAME[n].id for n in ("plant", "fruit", "post"))
INPUT_SIZE = (256, 144)  # network input (width, height); VGA's aspect ratio


@dataclass(frozen=True)
class Sample:
    image: np.ndarray  # (H, W, 3) uint8 BGR, rendered (before augment)
    labels: np.ndarray  # (H, W) uint8 class ids of osiris_ros.semantics


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _range(rng: np.random.Generator, lo: float, hi: float, spread: float) -> tuple[float, float]:
    a = _u(rng, lo, hi)
    return (a, a * (1.0 + spread))


def random_crop(rng: np.random.Generator, vine: bool) -> CropProfile:
    """A crop of random shape: a bush (berries) or a vine on a trunk with trellis posts."""
    leaf = np.array([_u(rng, 0.06, 0.26), _u(rng, 0.16, 0.40), _u(rng, 0.02, 0.12)])
    if rng.random() < 0.15:  # yellowing / autumn foliage
        leaf[0] = _u(rng, 0.25, 0.45)
    fruit_rgb = rng.uniform(0.03, 0.5, 3)
    fruit = FruitProfile(
        count=_range(rng, 5, 20, 0.6),
        radius=_range(rng, 0.006, 0.014, 0.3),
        color=tuple(fruit_rgb),
        zone=(0.35, 0.65) if vine else (0.2, 0.95),
        bunch=int(rng.integers(8, 16)) if vine else int(rng.integers(1, 7)),
        bunch_length=_u(rng, 0.08, 0.2) if vine else 0.05,
    )
    h = _u(rng, 0.5, 1.9)
    return CropProfile(
        spacing=_range(rng, 0.6, 1.6, 0.4),
        missing=_u(rng, 0.0, 0.15),
        height=(h, h * _u(rng, 1.05, 1.4)),
        width=_range(rng, 0.5, 1.8, 0.3),
        depth=_range(rng, 0.35, 0.9, 0.3),
        min_gap=_u(rng, -0.1, 0.3),
        canopy_base=_u(rng, 0.4, 0.9) * h if vine else _u(rng, 0.0, 0.1),
        lobes=_range(rng, 3, 9, 0.5),
        roughness=_u(rng, 0.1, 0.35),
        leaf_clusters=_range(rng, 5, 40, 0.5),
        leaf_cluster_radius=_range(rng, 0.04, 0.12, 0.5),
        trunk_radius=_u(rng, 0.02, 0.05) if vine else 0.0,
        leaf_color=tuple(leaf),
        color_jitter=_u(rng, 0.02, 0.08),
        fruit=fruit,
        soil_strip=_u(rng, 0.4, 1.4),
        post_height=h * _u(rng, 1.0, 1.3) if vine else 1.6,
        post_radius=_u(rng, 0.03, 0.07),
        post_every=_u(rng, 4.0, 8.0) if (vine or rng.random() < 0.2) else 0.0,
    )


def random_profile(rng: np.random.Generator) -> FarmProfile:
    """A small random farm (1-2 sections of 3-4 lines) with a drive through its lanes."""
    n_sec = int(rng.integers(1, 3))
    crops, sections = {}, []
    for i in range(n_sec):
        name = f"crop{i}"
        crops[name] = random_crop(rng, vine=rng.random() < 0.45)
        sections.append(SectionProfile(name, int(rng.integers(3, 5)), _u(rng, 8, 14), _u(rng, 2.4, 3.6)))
    lanes = tuple((s, r) for s in range(n_sec) for r in range(sections[s].lines - 1))
    lanes = tuple(lanes[i] for i in sorted(rng.choice(len(lanes), min(2, len(lanes)), replace=False)))
    return FarmProfile(
        name="train",
        crops=crops,
        sections=tuple(sections),
        headland_width=_u(rng, 4.0, 8.0),
        curvature_amplitude=_u(rng, 0.0, 0.6),
        treeline_distance=_u(rng, 4.0, 20.0) if rng.random() < 0.8 else 0.0,
        ground=GroundProfile(
            slope=(_u(rng, -0.03, 0.03), _u(rng, -0.03, 0.03)),
            undulation=_u(rng, 0.0, 0.08),
            path_width=_u(rng, 0.5, 1.4),
            margin=8.0,
            horizon=150.0,
        ),
        sun=SunProfile(_u(rng, 0, 360), _u(rng, 12, 75), _u(rng, 0.2, 0.55), _u(rng, 0.5, 1.2)),
        trajectory=TrajectoryProfile(lanes=lanes, start_before=1.0),
    )


def random_variant(rng: np.random.Generator) -> textures.TextureVariant:
    """Texture shapes drawn in the training ranges (a held-out style may lie outside them)."""
    return textures.TextureVariant(
        leaf_size=_u(rng, 0.6, 1.4),
        leaf_count=_u(rng, 0.6, 1.3),
        leaf_elongation=_u(rng, 0.6, 1.8),
        blade_length=_u(rng, 0.6, 1.5),
        grain_size=_u(rng, 0.6, 1.5),
        grain_count=_u(rng, 0.5, 1.3),
    )


#: texture shapes of the held-out style (config/farms/unseen_style.yaml): outside random_variant's ranges
HELD_OUT_TEXTURES = textures.TextureVariant(
    leaf_size=1.7, leaf_count=1.6, leaf_elongation=2.6, blade_length=2.0, grain_size=2.0, grain_count=0.35
)


def random_camera(rng: np.random.Generator, size: tuple[int, int] = INPUT_SIZE) -> StereoCamera:
    w, h = size
    f = w * _u(rng, 0.32, 0.75)  # horizontal field of view ~ 67-115 degrees
    return StereoCamera(w, h, f, f, (w - 1) / 2 + _u(rng, -3, 3), (h - 1) / 2 + _u(rng, -3, 3))


def _camera_pose(rng: np.random.Generator, T_base: np.ndarray) -> np.ndarray:
    """Left optical pose in odom: a random mount (height, pitch, roll), yaw and lateral offset."""
    mount = T_base_camera(_u(rng, 0.4, 1.7), _u(rng, -8.0, 30.0))
    yaw = np.deg2rad(_u(rng, -25, 25) if rng.random() < 0.85 else _u(rng, -180, 180))
    roll = np.deg2rad(_u(rng, -4, 4))
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[1, 3] = _u(rng, -0.5, 0.5)
    R_roll = np.eye(4)
    R_roll[:3, :3] = [[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]]
    return T_base @ T @ mount @ R_roll


def render_random_views(
    seed: int,
    views: int,
    camera: StereoCamera | None = None,
    size: tuple[int, int] = INPUT_SIZE,
    profile: FarmProfile | None = None,
    variant: textures.TextureVariant | None = None,
) -> list[StereoFrame]:
    """``views`` stereo frames of one random farm (or of ``profile``) from random camera poses, by
    ``camera`` (default: a random one at ``size`` (width, height)); no sensor blur or noise (see
    :func:`augment`). Mostly views into the rows: few crop pixels are kept 1 time in 5."""
    rng = np.random.default_rng(seed)
    profile = profile or random_profile(rng)
    camera = camera or random_camera(rng, size)
    farm, traj = generate_farm(replace(profile, seed=seed), seed, camera)
    renderer = StereoRenderer(
        farm, camera, nthreads=1, noise=0.0, blur_sigma=0.0, exposure=_u(rng, 0.7, 1.4), seed=seed
    )
    renderer.atlas = textures.build_atlas(seed, variant=variant or random_variant(rng))
    out: list[StereoFrame] = []
    for _ in range(4 * views):
        if len(out) == views:
            break
        frame = renderer.render(_camera_pose(rng, traj.T[int(rng.integers(len(traj.times)))]))
        crop = np.isin(frame.labels, (PLANT_ID, FRUIT_ID, POST_ID)).mean()
        if crop > 0.08 or rng.random() < 0.2:
            out.append(frame)
    renderer.pool.shutdown()
    return out


def render_farm_samples(
    seed: int,
    views: int,
    size: tuple[int, int] = INPUT_SIZE,
    profile: FarmProfile | None = None,
    variant: textures.TextureVariant | None = None,
) -> list[Sample]:
    """``views`` left images of one random farm (or of ``profile``) at ``size`` (width, height)."""
    frames = render_random_views(seed, views, None, size, profile, variant)
    return [Sample(f.left, f.labels) for f in frames]


@dataclass(frozen=True)
class Photometry:
    """A camera's photometric randomisation (:func:`draw_photometry`), applied alike to the views of a
    stereo pair by :func:`apply_photometry` (each view gets its own sensor noise)."""

    class_gains: dict[int, np.ndarray]  # class id -> gain per BGR channel
    exposure: float
    white_balance: np.ndarray
    gamma: float
    saturation: float  # 1 = unchanged
    blur_sigma: float  # px, 0 = none
    noise_sigma: float  # of [0, 1] intensities
    jpeg_quality: int  # 0 = no JPEG


def draw_photometry(rng: np.random.Generator, classes) -> Photometry:
    """Random photometry for the class ids ``classes``: per-class colour shifts (soil, tracks, grass and
    foliage colours differ between farms), exposure, white balance, tone curve, saturation, blur,
    noise, JPEG."""
    gains = {int(c): rng.uniform(0.75, 1.25, 3).astype(np.float32) for c in classes if rng.random() < 0.5}
    exposure = rng.uniform(0.55, 1.6)
    white_balance = rng.uniform(0.8, 1.2, 3).astype(np.float32)
    gamma = rng.uniform(0.7, 1.4)
    saturation = rng.uniform(0.5, 1.4) if rng.random() < 0.3 else 1.0
    blur = rng.uniform(0.3, 1.4) if rng.random() < 0.6 else 0.0
    noise = rng.uniform(0.0, 0.04)
    jpeg = int(rng.integers(35, 95)) if rng.random() < 0.7 else 0
    return Photometry(gains, exposure, white_balance, gamma, saturation, blur, noise, jpeg)


def apply_photometry(
    p: Photometry, rng: np.random.Generator, image: np.ndarray, labels: np.ndarray
) -> np.ndarray:
    """``p`` on one BGR uint8 image with its class ids (``rng`` draws the sensor noise)."""
    img = image.astype(np.float32) / 255.0
    for cls, gain in p.class_gains.items():
        img[labels == cls] *= gain
    img *= np.float32(p.exposure) * p.white_balance
    img = np.clip(img, 0.0, 1.0) ** np.float32(p.gamma)
    if p.saturation != 1.0:
        grey = img.mean(axis=2, keepdims=True)
        img = np.clip(grey + (img - grey) * np.float32(p.saturation), 0.0, 1.0)
    if p.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
    img += rng.normal(0.0, p.noise_sigma, img.shape).astype(np.float32)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if p.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, p.jpeg_quality])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def augment(rng: np.random.Generator, image: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Camera-like photometric randomisation of one BGR uint8 image (labels stay valid)."""
    return apply_photometry(draw_photometry(rng, np.unique(labels)), rng, image, labels)
