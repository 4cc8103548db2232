"""Procedural row-crop farm: generation, the odom-frame farm model, and its file.

`generate_farm(profile, seed)` lays out the farm (layout.py: sections of planting lines, plants with
missing slots, posts, headlands, gap roads, sloped undulating ground), builds the meshes
(plants.py: canopies, trunks, fruit, posts, windbreak trees), the ground class raster (soil strips
under the lines, path tracks on lane centres / headlands / roads, grass), bakes sun shadows (per
face for objects, a raster for the ground, so rendering needs one ray cast per pixel), plans the
drive (trajectory.py) and writes the ground truth (ground_truth.py). Everything is finally
expressed in `odom` = the robot's first base_link pose (COMMON conventions), so ground truth and
bag share one frame.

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
from osiris_ros.sim.ground_truth import ground_truth_json
from osiris_ros.sim.layout import Ground, Layout, lateral_offset, make_layout
from osiris_ros.sim.plants import POST_ID, MeshBuilder, build_plant, build_treeline, jitter_color, prism
from osiris_ros.sim.profile import FarmProfile
from osiris_ros.sim.trajectory import Trajectory, build_trajectory, plan_path

SOIL_ID = CLASS_BY_NAME["soil"].id
PATH_ID = CLASS_BY_NAME["path"].id
SKY_ID = CLASS_BY_NAME["sky"].id
GRASS_ID = CLASS_BY_NAME["grass"].id
FARM_SCHEMA = "osiris_sim_farm/1"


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
    T_odom_farm: np.ndarray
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
    def T_farm_odom(self) -> np.ndarray:
        return np.linalg.inv(self.T_odom_farm)

    @property
    def T_base_camera(self) -> np.ndarray:
        return T_base_camera(self.camera_height, self.camera_pitch_deg)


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
    X, Y = np.meshgrid(xs, ys)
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
        mb.add(base + pv, pf, textures.WOOD, POST_ID, jitter_color(rng, [0.33, 0.26, 0.18], 0.05))
        post["position"] = base
    if profile.treeline_distance > 0:
        d = profile.treeline_distance
        build_treeline(mb, rng, (lay.x_min - d, lay.x_max + d, lay.y_min - d, lay.y_max + d), ground.height)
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
    T_odom_farm = np.linalg.inv(traj_farm.T[0])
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
        profile, lay, ground, T_odom_farm, verts_odom[: len(obj_v)], obj_f, plant_faces
    )
    return farm, traj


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
