"""Plant, post and tree meshes of the synthetic farm (farm frame).

A canopy is a cluster of ellipsoidal lobes (perturbed icospheres: two octaves of random sinusoids
of direction displace the surface), optionally on a trunk; fruit are small octahedra on the outer
canopy surface within a height zone, single (berries) or in hanging cone-shaped bunches (grapes).
Every face carries a material (textures.py id), a semantic class (osiris_ros.semantics) and a
linear RGB colour with per-plant, per-lobe and per-face jitter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from osiris_ros.semantics import CLASS_BY_NAME
from osiris_ros.sim import textures
from osiris_ros.sim.profile import CropProfile

UNKNOWN_ID = CLASS_BY_NAME["unknown"].id
PLANT_ID = CLASS_BY_NAME["plant"].id
FRUIT_ID = CLASS_BY_NAME["fruit"].id
POST_ID = CLASS_BY_NAME["post"].id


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


def jitter_color(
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
    leaf = jitter_color(rng, crop.leaf_color, crop.color_jitter)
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
        col = jitter_color(rng, leaf, crop.color_jitter * 0.6, len(uf))
        mb.add(verts, uf, textures.LEAF, PLANT_ID, col)
        lobes.append((c, r, disp))
    if crop.trunk_radius > 0 and z0 > 0:
        tv, tf = prism(crop.trunk_radius, -0.05, z0 + 0.15, 6)
        mb.add(base + tv, tf, textures.WOOD, PLANT_ID, jitter_color(rng, [0.25, 0.17, 0.1], 0.05))
    _add_leaf_clusters(mb, rng, crop, base, lobes, height, leaf)
    _add_fruit(mb, rng, crop, base, lobes, height)


def _surface_points(
    rng: np.random.Generator,
    lobes: list[tuple[np.ndarray, np.ndarray, Callable]],
    n: int,
    zone: tuple[float, float],
    height: float,
) -> np.ndarray:
    """Up to `n` random points on the outer canopy surface (inside no other lobe), z/height in `zone`."""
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
    q = (pts[:, None, :] - cs[None]) / rs[None]
    inside = (q**2).sum(axis=2) < 0.85
    inside[np.arange(len(pts)), which] = False
    zf = pts[:, 2] / height
    ok = ~inside.any(axis=1) & (zf >= zone[0]) & (zf <= zone[1])
    return pts[ok][:n]


def _add_leaf_clusters(
    mb: MeshBuilder,
    rng: np.random.Generator,
    crop: CropProfile,
    base: np.ndarray,
    lobes: list[tuple[np.ndarray, np.ndarray, Callable]],
    height: float,
    leaf: np.ndarray,
) -> None:
    """Small bumpy leaf clusters half-sunk into the canopy surface: a ragged, leafy silhouette."""
    n = int(rng.uniform(*crop.leaf_clusters))
    if n <= 0:
        return
    uv, uf = icosphere(1)
    for p in _surface_points(rng, lobes, n, (0.0, 1.0), height):
        r = rng.uniform(*crop.leaf_cluster_radius) * rng.uniform(0.7, 1.3, 3)
        disp = _lobe_displacement(rng, 0.3)
        mb.add(
            base + p + uv * r * disp(uv)[:, None],
            uf,
            textures.LEAF,
            PLANT_ID,
            jitter_color(rng, leaf, crop.color_jitter, len(uf)),
        )


def _add_fruit(
    mb: MeshBuilder,
    rng: np.random.Generator,
    crop: CropProfile,
    base: np.ndarray,
    lobes: list[tuple[np.ndarray, np.ndarray, Callable]],
    height: float,
) -> None:
    fr = crop.fruit
    n = int(rng.uniform(*fr.count))
    if n <= 0:
        return
    pts = _surface_points(rng, lobes, n, fr.zone, height)
    if not len(pts):
        return
    iv, ifc = OCTAHEDRON  # berries are a few pixels wide: 8 faces suffice
    color = jitter_color(rng, fr.color, fr.color_jitter)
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
        jitter_color(rng, color, fr.color_jitter, k * len(ifc)),
    )


def build_treeline(
    mb: MeshBuilder,
    rng: np.random.Generator,
    bounds: tuple[float, float, float, float],
    height_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> None:
    """Windbreak trees (class unknown) on the rectangle `bounds` (x0, x1, y0, y1): a natural horizon."""
    x0, x1, y0, y1 = bounds
    uv, uf = icosphere(2)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        for s in np.arange(rng.uniform(0, 3), length, 1.0):
            if rng.random() > 0.2:  # ~one tree every 5 m on average
                continue
            xy = a + (b - a) * s / length + rng.normal(0, 0.8, 2)
            base = np.array([xy[0], xy[1], float(height_fn(xy[0], xy[1]))])
            height = rng.uniform(6.0, 12.0)
            leaf = jitter_color(rng, [0.07, 0.15, 0.05], 0.08)
            for _ in range(int(rng.integers(3, 6))):
                r = np.array([rng.uniform(1.5, 3.0), rng.uniform(1.5, 3.0), rng.uniform(1.5, 3.0)])
                c = np.array([*rng.normal(0, 1.0, 2), rng.uniform(height * 0.45, height - r[2])])
                disp = _lobe_displacement(rng, 0.25)
                mb.add(
                    base + c + uv * r * disp(uv)[:, None],
                    uf,
                    textures.LEAF,
                    UNKNOWN_ID,
                    jitter_color(rng, leaf, 0.05, len(uf)),
                )
            tv, tf = prism(0.2, -0.1, height * 0.5, 6)
            mb.add(base + tv, tf, textures.WOOD, UNKNOWN_ID, jitter_color(rng, [0.2, 0.15, 0.1], 0.05))
