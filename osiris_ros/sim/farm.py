"""Procedural row-crop farm: geometry, ground truth, robot drive, and the farm model file.

`generate_farm(profile, seed)` lays out sections of planting lines side by side (lines along the farm
x axis, `lane_spacing` apart, optional gentle common curvature), plants in every line at random
spacing with missing slots, posts at the line ends (and optional trellis posts), headlands at both
ends, a gap road between sections, and ground with slope and gentle undulation. Plants are meshes:
clusters of perturbed icosphere lobes (canopy) with optional trunk and fruit (single berries or
bunches). Sun shadows are baked (per face for plants/posts, a raster for the ground) so rendering
needs one ray cast per pixel. Everything is finally expressed in `odom` = the robot's first
base_link pose (COMMON conventions), so ground truth and bag share one frame.

Farm model directory (written by `save_farm`, read by `load_farm`):
  farm.json   {"schema": "osiris_sim_farm/1", "name", "camera" (StereoCamera dict), "T_odom_farm"
               (4x4), "sun" {"direction" (odom, unit, towards the sun), "ambient", "strength"},
               "texture_seed", "raster" {"origin" [x0, y0] farm frame, "resolution" m},
               "camera_height", "camera_pitch_deg"}
  farm.npz    vertices (V,3) float32 odom; faces (F,3) uint32; face_material (F,) uint8 (textures.py
              ids, 255 = ground); face_class (F,) uint8 (osiris_ros.semantics ids, 0 for ground faces);
              face_color (F,3) float16 linear RGB; face_light (F,) uint8 baked sun visibility;
              raster_class / raster_light / raster_tint (H,W) uint8 ground raster in the farm frame
  trajectory.npz  times (N,) s, T_odom_base (N,4,4) (the drive the bag was rendered from)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from osiris_ros.semantics import CLASS_BY_NAME
from osiris_ros.sim import textures
from osiris_ros.sim.camera import StereoCamera, T_base_camera
from osiris_ros.sim.profile import CropProfile, FarmProfile, profile_to_dict
from osiris_ros.sim.trajectory import Trajectory, build_trajectory, plan_path

UNKNOWN_ID = CLASS_BY_NAME["unknown"].id
SOIL_ID = CLASS_BY_NAME["soil"].id
PATH_ID = CLASS_BY_NAME["path"].id
PLANT_ID = CLASS_BY_NAME["plant"].id
FRUIT_ID = CLASS_BY_NAME["fruit"].id
POST_ID = CLASS_BY_NAME["post"].id
SKY_ID = CLASS_BY_NAME["sky"].id
GRASS_ID = CLASS_BY_NAME["grass"].id
FARM_SCHEMA = "osiris_sim_farm/1"
GT_SCHEMA = "osiris_ground_truth/1"


@dataclass
class Ground:
    """Ground height z = slope . (x, y) + undulation (two products of sinusoids), farm frame."""

    slope: tuple[float, float]
    amplitude: float
    wavelength: float
    phases: np.ndarray  # (4,)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        k = 2 * np.pi / self.wavelength
        p = self.phases
        und = np.sin(k * x + p[0]) * np.sin(0.7 * k * y + p[1]) + 0.5 * np.sin(
            0.37 * k * x + 1.3 * k * y + p[2]
        )
        return self.slope[0] * x + self.slope[1] * y + self.amplitude * und / 1.5

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = 2 * np.pi / self.wavelength
        p = self.phases
        a = self.amplitude / 1.5
        c = np.cos(0.37 * k * x + 1.3 * k * y + p[2])
        gx = self.slope[0] + a * (k * np.cos(k * x + p[0]) * np.sin(0.7 * k * y + p[1]) + 0.5 * 0.37 * k * c)
        gy = self.slope[1] + a * (
            0.7 * k * np.sin(k * x + p[0]) * np.cos(0.7 * k * y + p[1]) + 0.5 * 1.3 * k * c
        )
        return gx, gy


@dataclass
class GroundRaster:
    """Ground class / baked sun light / colour tint on a regular farm-frame grid."""

    origin: np.ndarray  # (2,) farm-frame x, y of cell (0, 0)
    resolution: float
    classes: np.ndarray  # (H, W) uint8, row = y index, col = x index
    light: np.ndarray  # (H, W) uint8, 255 = sunlit
    tint: np.ndarray  # (H, W) uint8, 128 = neutral
    _packed: np.ndarray | None = field(default=None, repr=False)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(class, light, tint) at farm-frame points; outside the raster: grass, lit, neutral."""
        h, w = self.classes.shape
        ix = np.floor((x - self.origin[0]) * (1.0 / self.resolution)).astype(np.int64)
        iy = np.floor((y - self.origin[1]) * (1.0 / self.resolution)).astype(np.int64)
        outside = (ix < 0) | (ix >= w) | (iy < 0) | (iy >= h)
        flat = np.clip(iy, 0, h - 1) * w + np.clip(ix, 0, w - 1)
        if self._packed is None:  # one 4-byte gather per point instead of three
            self._packed = np.stack([self.classes, self.light, self.tint, self.tint], axis=-1).reshape(-1, 4)
        rec = np.take(self._packed, flat, axis=0)
        cls, light, tint = (np.ascontiguousarray(rec[:, i]) for i in range(3))
        if outside.any():
            cls[outside], light[outside], tint[outside] = GRASS_ID, 255, 128
        return cls, light, tint


@dataclass
class Farm:
    """A farm model in the odom frame: triangle mesh with per-face material/class/colour + ground raster."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    face_class: np.ndarray
    face_color: np.ndarray
    face_light: np.ndarray
    raster: GroundRaster
    T_odom_farm: np.ndarray  # noqa: N815
    sun_direction: np.ndarray  # (3,) odom, unit vector towards the sun
    ambient: float
    sun_strength: float
    texture_seed: int
    camera: StereoCamera
    camera_height: float = 0.7
    camera_pitch_deg: float = 10.0
    ground_truth: dict = field(default_factory=dict)
    _scene: o3d.t.geometry.RaycastingScene | None = field(default=None, repr=False)

    @property
    def scene(self) -> o3d.t.geometry.RaycastingScene:
        """Open3D raycasting scene of the whole mesh (built once, on first use)."""
        if self._scene is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(self.vertices, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(self.faces, dtype=np.uint32)),
            )
            self._scene = scene
        return self._scene

    @property
    def T_farm_odom(self) -> np.ndarray:  # noqa: N802
        return np.linalg.inv(self.T_odom_farm)

    @property
    def T_base_camera(self) -> np.ndarray:  # noqa: N802
        return T_base_camera(self.camera_height, self.camera_pitch_deg)


# ----------------------------------------------------------------------------------------------
# mesh building blocks


class MeshBuilder:
    """Accumulates triangles with per-face material, class, colour."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.mat: list[np.ndarray] = []
        self.cls: list[np.ndarray] = []
        self.col: list[np.ndarray] = []
        self.n = 0
        self.nf = 0

    def add(self, verts: np.ndarray, faces: np.ndarray, material: int, cls: int, color: np.ndarray) -> None:
        nf = len(faces)
        self.v.append(np.asarray(verts, dtype=np.float32))
        self.f.append(np.asarray(faces, dtype=np.int64) + self.n)
        self.mat.append(np.full(nf, material, np.uint8))
        self.cls.append(np.full(nf, cls, np.uint8))
        color = np.asarray(color, dtype=np.float32)
        self.col.append(np.broadcast_to(color, (nf, 3)) if color.ndim == 1 else color)
        self.n += len(verts)
        self.nf += nf

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (
            np.concatenate(self.v),
            np.concatenate(self.f),
            np.concatenate(self.mat),
            np.concatenate(self.cls),
            np.concatenate(self.col).astype(np.float32),
        )


_ICO: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere (vertices, faces)."""
    if subdivisions not in _ICO:
        mesh = o3d.geometry.TriangleMesh.create_icosahedron(1.0)
        if subdivisions:
            mesh = mesh.subdivide_midpoint(subdivisions)
        v = np.asarray(mesh.vertices)
        _ICO[subdivisions] = (v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(mesh.triangles))
    return _ICO[subdivisions]


OCTAHEDRON = (
    np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64),
    np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]),
)


def prism(radius: float, z0: float, z1: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Closed-top vertical prism around the z axis (vertices, faces)."""
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    v = np.concatenate([np.c_[ring, np.full(sides, z0)], np.c_[ring, np.full(sides, z1)], [[0, 0, z1]]])
    i = np.arange(sides)
    j = (i + 1) % sides
    faces = np.concatenate(
        [
            np.stack([i, j, j + sides], 1),
            np.stack([i, j + sides, i + sides], 1),
            np.stack([i + sides, j + sides, np.full(sides, 2 * sides)], 1),
        ]
    )
    return v, faces


def _lobe_displacement(rng: np.random.Generator, roughness: float):
    """Random smooth radial displacement of a unit sphere: two octaves of sinusoids in direction."""
    w = rng.normal(size=(10, 3))
    freq = np.r_[rng.uniform(1.5, 4.0, 6), rng.uniform(6.0, 11.0, 4)]
    w *= (freq / np.linalg.norm(w, axis=1))[:, None]
    amp = np.r_[np.full(6, roughness / 2.5), np.full(4, roughness * 0.35 / 2.0)]
    ph = rng.uniform(0, 2 * np.pi, 10)
    return lambda dirs: 1.0 + np.sin(dirs @ w.T + ph) @ amp


def _jitter_color(
    rng: np.random.Generator, base: np.ndarray, jitter: float, n: int | None = None
) -> np.ndarray:
    shape = (3,) if n is None else (n, 3)
    bright = rng.normal(1.0, jitter * 3, () if n is None else (n, 1))
    return np.clip(np.asarray(base) * bright * (1.0 + rng.normal(0, jitter, shape)), 0.005, 1.0)


@dataclass
class PlantSpec:
    id: int
    line: int
    section: int
    crop: str
    base: np.ndarray  # farm-frame (x, y, z) on the ground
    max_width: float = np.inf  # canopy extent along the line allowed by the neighbours (crop min_gap)


def build_plant(mb: MeshBuilder, rng: np.random.Generator, spec: PlantSpec, crop: CropProfile) -> None:
    """Canopy lobes (+ trunk) and fruit of one plant, appended to `mb` (farm frame)."""
    height = rng.uniform(*crop.height)
    width = min(rng.uniform(*crop.width), spec.max_width)
    depth = rng.uniform(*crop.depth)
    base = spec.base
    z0 = crop.canopy_base
    span = height - z0
    leaf = _jitter_color(rng, crop.leaf_color, crop.color_jitter)
    uv, uf = icosphere(crop.lobe_subdivisions)
    n_lobes = int(rng.integers(int(crop.lobes[0]), int(crop.lobes[1]) + 1))
    lobes = []
    for k in range(n_lobes):
        r = np.array([width, depth, span]) * rng.uniform([0.22, 0.28, 0.24], [0.34, 0.4, 0.36])
        c = np.zeros(3)
        c[:2] = rng.uniform(-1, 1, 2) * np.maximum([width / 2 - r[0], depth / 2 - r[1]], 0.02)
        if k == 0:
            c[2] = z0 + span - r[2]
        elif k == 1 and z0 == 0.0:
            c[2] = 0.8 * r[2]
        else:
            c[2] = z0 + rng.uniform(r[2] * 0.8, max(span - r[2], r[2] * 0.9))
        disp = _lobe_displacement(rng, crop.roughness)
        verts = base + c + uv * r * disp(uv)[:, None]
        col = _jitter_color(rng, leaf, crop.color_jitter * 0.6, len(uf))
        mb.add(verts, uf, textures.LEAF, PLANT_ID, col)
        lobes.append((c, r, disp))
    if crop.trunk_radius > 0 and z0 > 0:
        tv, tf = prism(crop.trunk_radius, -0.05, z0 + 0.15, 6)
        mb.add(base + tv, tf, textures.WOOD, PLANT_ID, _jitter_color(rng, [0.25, 0.17, 0.1], 0.05))
    _add_fruit(mb, rng, crop, base, lobes, height)


def _add_fruit(
    mb: MeshBuilder,
    rng: np.random.Generator,
    crop: CropProfile,
    base: np.ndarray,
    lobes: list[tuple[np.ndarray, np.ndarray]],
    height: float,
) -> None:
    fr = crop.fruit
    n = int(rng.uniform(*fr.count))
    if n <= 0:
        return
    cand = rng.normal(size=(n * 8, 3))
    cand /= np.linalg.norm(cand, axis=1, keepdims=True)
    which = rng.integers(0, len(lobes), n * 8)
    cs = np.array([c for c, _, _ in lobes])
    rs = np.array([r for _, r, _ in lobes])
    scale = np.empty(len(cand))
    for k, (_, _, disp) in enumerate(lobes):
        sel = which == k
        scale[sel] = disp(cand[sel])
    pts = cs[which] + cand * rs[which] * scale[:, None]
    # keep points on the outer surface (inside no other lobe) within the fruit zone
    q = (pts[:, None, :] - cs[None]) / rs[None]
    inside = (q**2).sum(axis=2) < 0.85
    inside[np.arange(len(pts)), which] = False
    zf = pts[:, 2] / height
    ok = ~inside.any(axis=1) & (zf >= fr.zone[0]) & (zf <= fr.zone[1])
    pts = pts[ok][:n]
    if not len(pts):
        return
    iv, ifc = OCTAHEDRON  # berries are a few pixels wide: 8 faces suffice
    color = _jitter_color(rng, fr.color, fr.color_jitter)
    verts, faces = [], []
    k = 0
    for p in pts:
        if fr.bunch > 1:  # hanging bunch: berries in a downward cone below the attachment point
            m, ln = fr.bunch, fr.bunch_length
            dz = rng.uniform(0, ln, m)
            rad = 0.35 * ln * (1 - dz / (1.25 * ln)) * rng.uniform(0.2, 1.0, m)
            ang = rng.uniform(0, 2 * np.pi, m)
            centres = p + np.c_[rad * np.cos(ang), rad * np.sin(ang), -dz - fr.radius[1]]
        else:
            centres = p[None]
        for c in centres:
            rf = rng.uniform(*fr.radius)
            verts.append(base + c + iv * rf)
            faces.append(ifc + k * len(iv))
            k += 1
    mb.add(
        np.concatenate(verts),
        np.concatenate(faces),
        textures.FRUIT,
        FRUIT_ID,
        _jitter_color(rng, color, fr.color_jitter, k * len(ifc)),
    )


def build_treeline(
    mb: MeshBuilder, rng: np.random.Generator, lay: Layout, ground: Ground, distance: float
) -> None:
    """Windbreak trees (class unknown) on a rectangle `distance` m outside the farm: a natural horizon."""
    x0, x1 = lay.x_min - distance, lay.x_max + distance
    y0, y1 = lay.y_min - distance, lay.y_max + distance
    uv, uf = icosphere(2)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        for s in np.arange(rng.uniform(0, 3), length, 1.0):
            if rng.random() > 0.2:  # ~one tree every 5 m on average
                continue
            xy = a + (b - a) * s / length + rng.normal(0, 0.8, 2)
            base = np.array([xy[0], xy[1], float(ground.height(xy[0], xy[1]))])
            height = rng.uniform(6.0, 12.0)
            leaf = _jitter_color(rng, [0.07, 0.15, 0.05], 0.08)
            for _ in range(int(rng.integers(3, 6))):
                r = np.array([rng.uniform(1.5, 3.0), rng.uniform(1.5, 3.0), rng.uniform(1.5, 3.0)])
                c = np.array([*rng.normal(0, 1.0, 2), rng.uniform(height * 0.45, height - r[2])])
                disp = _lobe_displacement(rng, 0.25)
                mb.add(
                    base + c + uv * r * disp(uv)[:, None],
                    uf,
                    textures.LEAF,
                    UNKNOWN_ID,
                    _jitter_color(rng, leaf, 0.05, len(uf)),
                )
            tv, tf = prism(0.2, -0.1, height * 0.5, 6)
            mb.add(base + tv, tf, textures.WOOD, UNKNOWN_ID, _jitter_color(rng, [0.2, 0.15, 0.1], 0.05))


# ----------------------------------------------------------------------------------------------
# layout


@dataclass
class Layout:
    """Farm-frame layout: lines (with plants), rows, sections, lanes, posts."""

    lines: list[dict] = field(default_factory=list)  # id, section, crop, y, x0, x1
    plants: list[PlantSpec] = field(default_factory=list)
    posts: list[dict] = field(default_factory=list)  # id, line, xy
    x_min: float = 0.0
    x_max: float = 0.0
    y_min: float = 0.0
    y_max: float = 0.0


def lateral_offset(profile: FarmProfile, x: np.ndarray) -> np.ndarray:
    """Common lateral offset of all lines at farm x (gentle curvature)."""
    if profile.curvature_amplitude == 0.0:
        return np.zeros_like(np.asarray(x, dtype=np.float64))
    return profile.curvature_amplitude * np.sin(2 * np.pi * np.asarray(x) / profile.curvature_wavelength)


def _limit_canopies(plants: list[PlantSpec], crop: CropProfile) -> None:
    """Cap each canopy so neighbouring canopies along a line keep `crop.min_gap` free between them.

    The lobes' surface displacement reaches up to (1 + roughness) of the nominal half-width.
    """
    if crop.min_gap < 0 or len(plants) < 2:
        return
    x = np.array([p.base[0] for p in plants])
    gaps = np.diff(x)
    nearest = np.minimum(np.r_[np.inf, gaps], np.r_[gaps, np.inf])
    for p, d in zip(plants, nearest, strict=True):
        p.max_width = max((d - crop.min_gap) / (1.0 + crop.roughness), 0.2)


def make_layout(profile: FarmProfile, ground: Ground, rng: np.random.Generator) -> Layout:
    lay = Layout()
    y = 0.0
    for s_id, sec in enumerate(profile.sections):
        crop = profile.crops[sec.crop]
        for i in range(sec.lines):
            ly = y + i * sec.lane_spacing
            lid = len(lay.lines)
            lay.lines.append(
                {
                    "id": lid,
                    "section": s_id,
                    "crop": sec.crop,
                    "y": ly,
                    "x0": 0.0,
                    "x1": sec.line_length,
                    "spacing": sec.lane_spacing,
                }
            )
            x = rng.uniform(0.3, 0.6)
            while x < sec.line_length - 0.3:
                if rng.random() >= crop.missing:
                    py = ly + float(lateral_offset(profile, x)) + rng.normal(0, 0.03)
                    px = x + rng.normal(0, 0.02)
                    lay.plants.append(
                        PlantSpec(
                            len(lay.plants),
                            lid,
                            s_id,
                            sec.crop,
                            np.array([px, py, float(ground.height(px, py))]),
                        )
                    )
                x += rng.uniform(*crop.spacing)
            _limit_canopies([p for p in lay.plants if p.line == lid], crop)
            post_x = [-0.4, sec.line_length + 0.4]
            if crop.post_every > 0:
                post_x += list(np.arange(crop.post_every, sec.line_length - 0.5, crop.post_every))
            for px in post_x:
                py = ly + float(lateral_offset(profile, px))
                lay.posts.append({"id": len(lay.posts), "line": lid, "xy": np.array([px, py])})
        y += (sec.lines - 1) * sec.lane_spacing + profile.section_gap
    ymax_line = y - profile.section_gap
    amp = abs(profile.curvature_amplitude)
    lay.x_min = -profile.headland_width
    lay.x_max = max(s.line_length for s in profile.sections) + profile.headland_width
    lay.y_min = -profile.sections[0].lane_spacing - amp
    lay.y_max = ymax_line + profile.sections[-1].lane_spacing + amp
    return lay


# ----------------------------------------------------------------------------------------------
# ground raster and mesh


def _coarse_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> np.ndarray:
    """Smooth noise on `shape` from a random grid every `cells` cells (bicubic upsampling)."""
    gh, gw = shape[0] // cells + 3, shape[1] // cells + 3
    small = rng.standard_normal((gh, gw)).astype(np.float32)
    big = cv2.resize(small, (gw * cells, gh * cells), interpolation=cv2.INTER_CUBIC)
    return big[cells : cells + shape[0], cells : cells + shape[1]]


def ground_classes(
    profile: FarmProfile, lay: Layout, gx: np.ndarray, gy: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Class raster: soil strips under the lines, path tracks on lane centres / headlands / gaps, grass."""
    res = profile.ground.raster_resolution
    edge = 0.09 * _coarse_noise(rng, gx.shape, max(int(1.2 / res), 1)) + 0.025 * _coarse_noise(
        rng, gx.shape, max(int(0.25 / res), 1)
    )
    yl = gy - lateral_offset(profile, gx)
    cls = np.full(gx.shape, GRASS_ID, np.uint8)
    half_path = profile.ground.path_width / 2
    x_end = max(s.line_length for s in profile.sections)
    # headland tracks (whole farm width), centred in each headland
    for xc in (-profile.headland_width / 2, x_end + profile.headland_width / 2):
        cls[np.abs(gx - xc) < half_path * 1.5 + edge] = PATH_ID
    lines_by_sec: dict[int, list[dict]] = {}
    for ln in lay.lines:
        lines_by_sec.setdefault(ln["section"], []).append(ln)
    sec_ranges = []
    for s_id, lines in lines_by_sec.items():
        crop = profile.crops[profile.sections[s_id].crop]
        ys = np.array([ln["y"] for ln in lines])
        sp = profile.sections[s_id].lane_spacing
        x1 = lines[0]["x1"]
        in_x = (gx > -0.8) & (gx < x1 + 0.8)
        in_sec = in_x & (yl > ys[0] - sp / 2) & (yl < ys[-1] + sp / 2)
        k = np.clip(np.round((yl - ys[0]) / sp), 0, len(ys) - 1).astype(np.int64)
        d_line = np.abs(yl - ys[k])
        lane_c = ys[0] + (np.floor((yl - ys[0]) / sp) + 0.5) * sp
        d_lane = np.abs(yl - lane_c)
        inner = (yl > ys[0]) & (yl < ys[-1])
        cls[in_sec & inner & (d_lane < half_path + edge)] = PATH_ID
        cls[in_sec & (d_line < crop.soil_strip / 2 + edge)] = SOIL_ID
        sec_ranges.append((ys[0], ys[-1]))
    # gap roads between sections
    for (_, a_hi), (b_lo, _) in zip(sec_ranges[:-1], sec_ranges[1:], strict=True):
        yc = 0.5 * (a_hi + b_lo)
        cls[
            (np.abs(yl - yc) < half_path * 1.5 + edge)
            & (gx > -profile.headland_width)
            & (gx < x_end + profile.headland_width)
        ] = PATH_ID
    return cls


def ground_mesh(profile: FarmProfile, lay: Layout, ground: Ground) -> tuple[np.ndarray, np.ndarray]:
    """Ground grid: fine inside farm + margin, geometrically coarser out to the horizon."""
    g = profile.ground

    def axis(lo: float, hi: float) -> np.ndarray:
        inner = np.arange(lo, hi + g.mesh_resolution, g.mesh_resolution)
        out, step, x = [], g.mesh_resolution, 0.0
        while x < g.horizon:
            step *= 1.35
            x += step
            out.append(x)
        out = np.array(out)
        return np.concatenate([inner[0] - out[::-1], inner, inner[-1] + out])

    xs = axis(lay.x_min - g.margin, lay.x_max + g.margin)
    ys = axis(lay.y_min - g.margin, lay.y_max + g.margin)
    X, Y = np.meshgrid(xs, ys)  # noqa: N806
    verts = np.stack([X.ravel(), Y.ravel(), ground.height(X.ravel(), Y.ravel())], axis=1)
    nx = len(xs)
    i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (i * nx + j).ravel()
    b, c, d = a + 1, a + nx, a + nx + 1
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return verts, faces


def _sun_direction(profile: FarmProfile) -> np.ndarray:
    az, el = np.deg2rad(profile.sun.azimuth_deg), np.deg2rad(profile.sun.elevation_deg)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _sun_visible(
    scene: o3d.t.geometry.RaycastingScene, pts: np.ndarray, sun: np.ndarray, chunk: int = 2_000_000
) -> np.ndarray:
    """Boolean: is the sun visible from each point (no occluder along the sun ray)."""
    out = np.empty(len(pts), bool)
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        rays = np.concatenate([p, np.broadcast_to(sun, p.shape)], axis=1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        out[s : s + chunk] = ~np.isfinite(t)
    return out


def bake_face_light(
    occ: o3d.t.geometry.RaycastingScene,
    verts: np.ndarray,
    faces: np.ndarray,
    classes: np.ndarray,
    base_z: np.ndarray,
    sun: np.ndarray,
    chunk: int = 1_000_000,
) -> np.ndarray:
    """Per-face light (uint8): sun visibility from the face centre x canopy ambient occlusion."""
    lit = np.empty(len(faces), bool)
    ao = np.ones(len(faces), np.float32)
    for s0 in range(0, len(faces), chunk):
        sl = slice(s0, s0 + chunk)
        tri = verts[faces[sl]].astype(np.float32)
        cen = tri.mean(axis=1)
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        lit[sl] = _sun_visible(occ, cen + 0.004 * np.sign(nrm @ sun)[:, None] * nrm, sun)
        # foliage is darker towards the bottom of the canopy
        rel_h = np.clip((cen[:, 2] - base_z[sl]) / 1.2, 0.0, 1.0)
        plant = classes[sl] != POST_ID
        ao[sl][plant] = 0.55 + 0.45 * np.sqrt(rel_h[plant])
    return (255 * (0.12 + 0.88 * lit) * ao).astype(np.uint8)


def ground_raster(
    profile: FarmProfile,
    lay: Layout,
    ground: Ground,
    occ: o3d.t.geometry.RaycastingScene,
    sun: np.ndarray,
    rng: np.random.Generator,
) -> GroundRaster:
    """Ground classes, baked soft sun shadows of all objects and colour tint over farm + margin."""
    g = profile.ground
    res = g.raster_resolution
    x0, y0 = lay.x_min - g.margin, lay.y_min - g.margin
    nx = int(np.ceil((lay.x_max + g.margin - x0) / res))
    ny = int(np.ceil((lay.y_max + g.margin - y0) / res))
    gx, gy = np.meshgrid(x0 + (np.arange(nx) + 0.5) * res, y0 + (np.arange(ny) + 0.5) * res)
    classes = ground_classes(profile, lay, gx, gy, rng)
    pts = np.stack([gx.ravel(), gy.ravel(), ground.height(gx.ravel(), gy.ravel()) + 0.01], axis=1)
    light = _sun_visible(occ, pts, sun).reshape(gx.shape).astype(np.float32)
    light = cv2.GaussianBlur(light, (0, 0), max(0.03 / res, 0.5))
    tint = (
        128
        + 22 * _coarse_noise(rng, gx.shape, max(int(1.5 / res), 1))
        + 10 * _coarse_noise(rng, gx.shape, max(int(0.3 / res), 1))
    )
    return GroundRaster(
        np.array([x0, y0]),
        res,
        classes,
        (255 * (0.12 + 0.88 * light)).astype(np.uint8),
        np.clip(tint, 1, 255).astype(np.uint8),
    )


# ----------------------------------------------------------------------------------------------
# generation


def generate_farm(
    profile: FarmProfile, seed: int | None = None, camera: StereoCamera | None = None
) -> tuple[Farm, Trajectory]:
    """Build the farm of `profile` (deterministic for `seed`, default the profile's) and the robot drive."""
    seed = profile.seed if seed is None else seed
    rng = np.random.default_rng(seed)
    camera = camera or StereoCamera.zed2i(profile.camera.resolution)
    g = profile.ground
    ground = Ground(g.slope, g.undulation, g.undulation_wavelength, rng.uniform(0, 2 * np.pi, 4))
    lay = make_layout(profile, ground, rng)

    # plants and posts (farm frame)
    mb = MeshBuilder()
    plant_faces = []
    for spec in lay.plants:
        f0 = mb.nf
        build_plant(mb, rng, spec, profile.crops[spec.crop])
        plant_faces.append((f0, mb.nf))
    for post in lay.posts:
        crop = profile.crops[lay.lines[post["line"]]["crop"]]
        xy = post["xy"]
        pv, pf = prism(crop.post_radius, -0.1, crop.post_height, 8)
        base = np.array([xy[0], xy[1], float(ground.height(xy[0], xy[1]))])
        mb.add(base + pv, pf, textures.WOOD, POST_ID, _jitter_color(rng, [0.33, 0.26, 0.18], 0.05))
        post["position"] = base
    if profile.treeline_distance > 0:
        build_treeline(mb, rng, lay, ground, profile.treeline_distance)
    obj_v, obj_f, obj_mat, obj_cls, obj_col = mb.arrays()

    sun = _sun_direction(profile)
    occ = o3d.t.geometry.RaycastingScene()
    occ.add_triangles(o3d.core.Tensor(obj_v.astype(np.float32)), o3d.core.Tensor(obj_f.astype(np.uint32)))
    base_z = np.zeros(len(obj_f), np.float32)  # ground height under each plant face
    for spec, (f0, f1) in zip(lay.plants, plant_faces, strict=True):
        base_z[f0:f1] = spec.base[2]
    face_light = bake_face_light(occ, obj_v, obj_f, obj_cls, base_z, sun)
    raster = ground_raster(profile, lay, ground, occ, sun, rng)
    gv, gf = ground_mesh(profile, lay, ground)
    verts = np.concatenate([obj_v, gv])
    faces = np.concatenate([obj_f, gf + len(obj_v)])
    nf_g = len(gf)
    material = np.concatenate([obj_mat, np.full(nf_g, textures.GROUND, np.uint8)])
    classes = np.concatenate([obj_cls, np.zeros(nf_g, np.uint8)])
    colors = np.concatenate([obj_col, np.ones((nf_g, 3), np.float32)])
    light = np.concatenate([face_light, np.full(nf_g, 255, np.uint8)])

    # the drive, and the odom frame = first base_link pose
    tp = profile.trajectory
    lanes = []
    for sec_id, row in tp.lanes:
        sec_lines = [ln for ln in lay.lines if ln["section"] == sec_id]
        a, b = sec_lines[row], sec_lines[row + 1]
        xs = np.linspace(-profile.headland_width, a["x1"] + profile.headland_width, 400)
        centre = np.stack([xs, 0.5 * (a["y"] + b["y"]) + lateral_offset(profile, xs)], axis=1)
        lanes.append((centre, a["x0"], a["x1"]))
    path = plan_path(lanes, tp)
    traj_farm = build_trajectory(path, ground.height, ground.gradient, tp, profile.camera.fps, rng)
    T_odom_farm = np.linalg.inv(traj_farm.T[0])  # noqa: N806
    traj = Trajectory(traj_farm.times, T_odom_farm @ traj_farm.T)

    verts_odom = verts @ T_odom_farm[:3, :3].T + T_odom_farm[:3, 3]
    farm = Farm(
        name=profile.name,
        vertices=verts_odom.astype(np.float32),
        faces=faces.astype(np.uint32),
        face_material=material,
        face_class=classes,
        face_color=colors,
        face_light=light,
        raster=raster,
        T_odom_farm=T_odom_farm,
        sun_direction=T_odom_farm[:3, :3] @ sun,
        ambient=profile.sun.ambient,
        sun_strength=profile.sun.strength,
        texture_seed=seed,
        camera=camera,
        camera_height=tp.camera_height,
        camera_pitch_deg=tp.camera_pitch_deg,
    )
    farm.ground_truth = ground_truth_json(
        profile, lay, ground, farm, verts_odom[: len(obj_v)], obj_f, plant_faces
    )
    return farm, traj


def _to_odom_xy(T: np.ndarray, xy: np.ndarray, ground: Ground) -> np.ndarray:  # noqa: N803
    """Farm-frame ground points (x, y, height(x, y)) -> odom x, y."""
    p = np.c_[xy, ground.height(xy[:, 0], xy[:, 1])] @ T[:3, :3].T + T[:3, 3]
    return p[:, :2]


def ground_truth_json(
    profile: FarmProfile,
    lay: Layout,
    ground: Ground,
    farm: Farm,
    obj_v_odom: np.ndarray,
    obj_f: np.ndarray,
    plant_faces: list[tuple[int, int]],
) -> dict:
    """The `osiris_ground_truth/1` document (COMMON.md) in the odom frame."""
    T = farm.T_odom_farm  # noqa: N806
    rows, lanes, sections = [], [], []
    line_rows: dict[int, list[int]] = {}
    for s_id, sec in enumerate(profile.sections):
        sec_lines = [ln for ln in lay.lines if ln["section"] == s_id]
        crop = profile.crops[sec.crop]
        row_ids = []
        for a, b in zip(sec_lines[:-1], sec_lines[1:], strict=True):
            xs = np.linspace(a["x0"], a["x1"], max(int(a["x1"] - a["x0"]) + 1, 2))
            yc = 0.5 * (a["y"] + b["y"]) + lateral_offset(profile, xs)
            cl = _to_odom_xy(T, np.c_[xs, yc], ground)
            rid = len(rows)
            rows.append(
                {
                    "id": rid,
                    "lines": [a["id"], b["id"]],
                    "centerline": cl.round(4).tolist(),
                    "width": sec.lane_spacing,
                    "section": s_id,
                }
            )
            lanes.append(
                {
                    "id": len(lanes),
                    "kind": "row",
                    "row": rid,
                    "centerline": cl.round(4).tolist(),
                    "width": round(sec.lane_spacing - float(np.mean(crop.depth)), 3),
                }
            )
            row_ids.append(rid)
            line_rows.setdefault(a["id"], []).append(rid)
            line_rows.setdefault(b["id"], []).append(rid)
        sp = sec.lane_spacing
        xs = np.linspace(-0.4, sec_lines[0]["x1"] + 0.4, max(int(sec_lines[0]["x1"]) + 1, 2))
        lo = sec_lines[0]["y"] - sp / 2 + lateral_offset(profile, xs)
        hi = sec_lines[-1]["y"] + sp / 2 + lateral_offset(profile, xs)
        poly = np.concatenate([np.c_[xs, lo], np.c_[xs[::-1], hi[::-1]]])
        sections.append(
            {
                "id": s_id,
                "crop": sec.crop,
                "rows": row_ids,
                "lines": [ln["id"] for ln in sec_lines],
                "polygon": _to_odom_xy(T, poly, ground).round(4).tolist(),
            }
        )
    x_end = max(s.line_length for s in profile.sections)
    ys = np.linspace(lay.y_min, lay.y_max, 8)
    for xc in (-profile.headland_width / 2, x_end + profile.headland_width / 2):
        cl = _to_odom_xy(T, np.c_[np.full_like(ys, xc), ys], ground)
        lanes.append(
            {
                "id": len(lanes),
                "kind": "headland",
                "row": None,
                "centerline": cl.round(4).tolist(),
                "width": profile.headland_width,
            }
        )
    for s_id in range(len(profile.sections) - 1):
        a = [ln for ln in lay.lines if ln["section"] == s_id][-1]
        xs = np.linspace(-profile.headland_width / 2, x_end + profile.headland_width / 2, 8)
        cl = _to_odom_xy(T, np.c_[xs, a["y"] + profile.section_gap / 2 + lateral_offset(profile, xs)], ground)
        lanes.append(
            {
                "id": len(lanes),
                "kind": "headland",
                "row": None,
                "centerline": cl.round(4).tolist(),
                "width": profile.section_gap - float(np.mean(profile.crops[a["crop"]].depth)),
            }
        )

    plants = []
    line_plants: dict[int, list[int]] = {ln["id"]: [] for ln in lay.lines}
    for spec, (f0, f1) in zip(lay.plants, plant_faces, strict=True):
        v = obj_v_odom[np.unique(obj_f[f0:f1])]
        lo, hi = v.min(axis=0), v.max(axis=0)
        plants.append(
            {
                "id": spec.id,
                "position": ((lo + hi) / 2).round(4).tolist(),
                "bbox_min": lo.round(4).tolist(),
                "bbox_max": hi.round(4).tolist(),
                "crop": spec.crop,
                "line": spec.line,
                "rows": line_rows.get(spec.line, []),
                "section": spec.section,
            }
        )
        line_plants[spec.line].append(spec.id)
    lines = []
    for ln in lay.lines:
        xs = np.linspace(ln["x0"], ln["x1"], max(int(ln["x1"] - ln["x0"]) + 1, 2))
        pts = _to_odom_xy(T, np.c_[xs, ln["y"] + lateral_offset(profile, xs)], ground)
        lines.append(
            {
                "id": ln["id"],
                "points": pts.round(4).tolist(),
                "crop": ln["crop"],
                "section": ln["section"],
                "plants": line_plants[ln["id"]],
            }
        )
    posts = []
    for p in lay.posts:
        pos = T[:3, :3] @ p["position"] + T[:3, 3]
        posts.append({"id": p["id"], "position": pos.round(4).tolist(), "line": p["line"]})
    return {
        "schema": GT_SCHEMA,
        "frame": "odom",
        "farm": profile.name,
        "profile": profile_to_dict(profile),
        "plants": plants,
        "lines": lines,
        "rows": rows,
        "sections": sections,
        "lanes": lanes,
        "posts": posts,
    }


# ----------------------------------------------------------------------------------------------
# farm model file


def save_farm(farm: Farm, directory: str | Path, trajectory: Trajectory | None = None) -> Path:
    """Write farm.json + farm.npz (+ trajectory.npz) into `directory` (created)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    np.savez(
        d / "farm.npz",
        vertices=farm.vertices,
        faces=farm.faces,
        face_material=farm.face_material,
        face_class=farm.face_class,
        face_color=farm.face_color.astype(np.float16),
        face_light=farm.face_light,
        raster_class=farm.raster.classes,
        raster_light=farm.raster.light,
        raster_tint=farm.raster.tint,
    )
    meta = {
        "schema": FARM_SCHEMA,
        "name": farm.name,
        "camera": farm.camera.to_dict(),
        "T_odom_farm": farm.T_odom_farm.tolist(),
        "sun": {
            "direction": farm.sun_direction.tolist(),
            "ambient": farm.ambient,
            "strength": farm.sun_strength,
        },
        "texture_seed": farm.texture_seed,
        "raster": {"origin": farm.raster.origin.tolist(), "resolution": farm.raster.resolution},
        "camera_height": farm.camera_height,
        "camera_pitch_deg": farm.camera_pitch_deg,
    }
    (d / "farm.json").write_text(json.dumps(meta, indent=1))
    if trajectory is not None:
        np.savez(d / "trajectory.npz", times=trajectory.times, T_odom_base=trajectory.T)
    return d


def load_farm(directory: str | Path) -> Farm:
    """Reload a farm model directory written by `save_farm` (see the module docstring)."""
    d = Path(directory)
    meta_path, npz_path = d / "farm.json", d / "farm.npz"
    if not meta_path.is_file() or not npz_path.is_file():
        raise FileNotFoundError(f"farm model directory {d}: expected farm.json and farm.npz")
    meta = json.loads(meta_path.read_text())
    if meta.get("schema") != FARM_SCHEMA:
        raise ValueError(f"{meta_path}: schema {meta.get('schema')!r}, expected {FARM_SCHEMA!r}")
    z = np.load(npz_path)
    raster = GroundRaster(
        np.asarray(meta["raster"]["origin"]),
        float(meta["raster"]["resolution"]),
        z["raster_class"],
        z["raster_light"],
        z["raster_tint"],
    )
    return Farm(
        name=meta["name"],
        vertices=z["vertices"],
        faces=z["faces"],
        face_material=z["face_material"],
        face_class=z["face_class"],
        face_color=z["face_color"].astype(np.float32),
        face_light=z["face_light"],
        raster=raster,
        T_odom_farm=np.asarray(meta["T_odom_farm"]),
        sun_direction=np.asarray(meta["sun"]["direction"]),
        ambient=float(meta["sun"]["ambient"]),
        sun_strength=float(meta["sun"]["strength"]),
        texture_seed=int(meta["texture_seed"]),
        camera=StereoCamera.from_dict(meta["camera"]),
        camera_height=float(meta["camera_height"]),
        camera_pitch_deg=float(meta["camera_pitch_deg"]),
    )


def load_trajectory(directory: str | Path) -> Trajectory:
    path = Path(directory) / "trajectory.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trajectory saved with this farm")
    z = np.load(path)
    return Trajectory(z["times"], z["T_odom_base"])
