"""Stereo renderer and ground-truth renderer for a farm model (open3d RaycastingScene, CPU, headless).

Public API (stable; the perception `ground_truth` backend and the plant tests use it):

    from osiris_ros.sim.farm import load_farm
    from osiris_ros.sim.renderer import render_ground_truth, StereoRenderer
    farm = load_farm("OUT/farm")                        # Farm (odom frame)
    depth, labels = render_ground_truth(farm, T_odom_cam_optical, camera)
        # depth: float32 (H, W) z-depth in metres along the optical axis, NaN where no surface (sky)
        # labels: uint8 (H, W) osiris_ros.semantics class ids (6 = sky where depth is NaN)
        # camera: any object with .width, .height and .K (3x3), e.g. StereoCamera or
        #         msg_adapters.camera_info.CameraModel; T_odom_cam_optical: 4x4 pose of the camera
    frame = StereoRenderer(farm).render(T_odom_left)    # StereoFrame: left, right (BGR uint8), depth, labels

Rendering is one ray cast per pixel (left and right rays in one call; rays have optical z = 1 so the
hit parameter is the z-depth). Shading: per-face base colour x world-anchored mip-mapped texture
(two incommensurate scales) x (ambient + Lambert sun term) with sun shadows baked at generation,
distance haze, a procedural sky with clouds, then sensor effects (slight optical blur, gamma,
independent per-camera noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from osiris_ros.sim import textures
from osiris_ros.sim.camera import StereoCamera, T_left_right, pixel_rays
from osiris_ros.sim.farm import GRASS_ID, PATH_ID, SKY_ID, SOIL_ID, Farm

INVALID = np.uint32(0xFFFFFFFF)
# ground class -> (texture id, linear RGB)
_GROUND_TEX = np.zeros(256, np.uint8)
_GROUND_RGB = np.ones((256, 3), np.float32)
for _cls, _tex, _rgb in (
    (SOIL_ID, textures.SOIL, (0.30, 0.20, 0.12)),
    (PATH_ID, textures.PATH, (0.42, 0.34, 0.24)),
    (GRASS_ID, textures.GRASS, (0.16, 0.26, 0.07)),
):
    _GROUND_TEX[_cls] = _tex
    _GROUND_RGB[_cls] = _rgb
# per projection axis: the two world coordinates used as texture (u, v)
_UV_AXES = np.array([[1, 2], [0, 2], [0, 1]])
SKY_ZENITH = np.array([0.18, 0.32, 0.62], np.float32)
SKY_HORIZON = np.array([0.62, 0.70, 0.80], np.float32)
HAZE_DISTANCE = 350.0  # m, e-folding distance of atmospheric haze


@dataclass
class StereoFrame:
    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray  # (H, W, 3) uint8 BGR
    depth: np.ndarray  # (H, W) float32 left z-depth, NaN = no hit
    labels: np.ndarray  # (H, W) uint8 left semantic class


def _cast(
    scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, dirs: np.ndarray, nthreads: int
) -> tuple[np.ndarray, np.ndarray]:
    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    out = scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    return out["t_hit"].numpy(), out["primitive_ids"].numpy()


def _camera_rays(camera, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
    d = pixel_rays(int(camera.width), int(camera.height), np.asarray(camera.K)) @ T[:3, :3].T.astype(
        np.float32
    )
    return np.broadcast_to(T[:3, 3].astype(np.float32), d.shape), d


def _ground_labels(farm: Farm, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    T = farm.T_farm_odom  # noqa: N806
    q = points[:, :2] @ T[:2, :2].T + points[:, 2:3] * T[:2, 2] + T[:2, 3]
    return farm.raster.lookup(q)


def render_ground_truth(
    farm: Farm,
    T_odom_cam_optical: np.ndarray,
    camera,  # noqa: N803
    nthreads: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth (depth float32 HxW metres NaN = no hit, labels uint8 HxW) for one camera pose."""
    T = np.asarray(T_odom_cam_optical, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_odom_cam_optical: expected a 4x4 matrix, got shape {T.shape}")
    h, w = int(camera.height), int(camera.width)
    o, d = _camera_rays(camera, T)
    t, prim = _cast(farm.scene, o, d, nthreads)
    hit = np.isfinite(t)
    labels = np.full(t.shape, SKY_ID, np.uint8)
    f = prim[hit]
    cls = farm.face_class[f]
    ground = farm.face_material[f] == textures.GROUND
    pts = o[hit][ground] + t[hit][ground, None] * d[hit][ground]
    cls[ground] = _ground_labels(farm, pts)[0]
    labels[hit] = cls
    depth = np.where(hit, t, np.nan).astype(np.float32)
    return depth.reshape(h, w), labels.reshape(h, w)


class StereoRenderer:
    """Photo-like stereo pairs + left ground truth of a farm for a rectified stereo camera."""

    def __init__(
        self,
        farm: Farm,
        camera: StereoCamera | None = None,
        nthreads: int = 0,
        noise: float = 1.5,
        blur_sigma: float = 0.55,
        exposure: float = 1.0,
        seed: int = 0,
    ) -> None:
        self.farm = farm
        self.camera = camera or farm.camera
        self.nthreads = nthreads
        self.noise = noise
        self.blur_sigma = blur_sigma
        self.exposure = exposure
        self.rng = np.random.default_rng(seed)
        self.atlas = textures.build_atlas(farm.texture_seed)
        self.dirs = pixel_rays(self.camera.width, self.camera.height, self.camera.K)
        tri = farm.vertices[farm.faces].astype(np.float32)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.normals = (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)
        self.axis = np.abs(self.normals).argmax(axis=1).astype(np.uint8)
        self.T_farm_odom = farm.T_farm_odom
        self.up = farm.T_odom_farm[:3, 2].astype(np.float32)  # farm z (gravity up) in odom
        self.sun = farm.sun_direction.astype(np.float32)
        _ = farm.scene  # build the BVH now

    def render(self, T_odom_left: np.ndarray) -> StereoFrame:  # noqa: N803
        """Render left and right images (one ray cast) and the left ground truth."""
        cam = self.camera
        T_r = T_odom_left @ T_left_right(cam.baseline)  # noqa: N806
        n = len(self.dirs)
        origins = np.empty((2 * n, 3), np.float32)
        dirs = np.empty((2 * n, 3), np.float32)
        for k, T in enumerate((T_odom_left, T_r)):  # noqa: N806
            dirs[k * n : (k + 1) * n] = self.dirs @ T[:3, :3].T.astype(np.float32)
            origins[k * n : (k + 1) * n] = T[:3, 3]
        t, prim = _cast(self.farm.scene, origins, dirs, self.nthreads)
        rgb, labels = self._shade(t, prim, origins, dirs)
        imgs = []
        for k in range(2):
            img = rgb[k * n : (k + 1) * n].reshape(cam.height, cam.width, 3)
            imgs.append(self._sensor(img))
        depth = np.where(np.isfinite(t[:n]), t[:n], np.nan).astype(np.float32).reshape(cam.height, cam.width)
        return StereoFrame(imgs[0], imgs[1], depth, labels[:n].reshape(cam.height, cam.width))

    def _shade(
        self, t: np.ndarray, prim: np.ndarray, origins: np.ndarray, dirs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        farm = self.farm
        hit = np.isfinite(t)
        idx = np.flatnonzero(hit)
        f = prim[idx]
        th = t[idx]
        d = dirs[idx]
        p = origins[idx] + th[:, None] * d
        mat = farm.face_material[f]
        cls = farm.face_class[f]
        color = farm.face_color[f]
        light = farm.face_light[f].astype(np.float32) * (1.0 / 255.0)
        axis = self.axis[f]
        g = np.flatnonzero(mat == textures.GROUND)
        if len(g):
            gcls, glight, gtint = _ground_labels(farm, p[g])
            cls[g] = gcls
            mat[g] = _GROUND_TEX[gcls]
            color[g] = _GROUND_RGB[gcls] * (gtint.astype(np.float32) * (1.0 / 128.0))[:, None]
            light[g] = glight.astype(np.float32) * (1.0 / 255.0)
            axis[g] = 2
        nrm = self.normals[f]
        dn = np.einsum("ij,ij->i", nrm, d)
        nrm = np.where((dn > 0)[:, None], -nrm, nrm)
        dlen = np.linalg.norm(d, axis=1)
        cos_i = np.abs(dn) / dlen
        dist = th * dlen
        footprint = dist / (self.camera.fx * np.maximum(cos_i, 0.2))
        uv = _UV_AXES[axis]
        rows = np.arange(len(p))
        u = p[rows, uv[:, 0]]
        v = p[rows, uv[:, 1]]
        tex = self.atlas.sample(mat, u, v, footprint)
        tex2 = self.atlas.sample(mat, 0.37 * u + 0.21 * v + 13.1, 0.37 * v - 0.21 * u + 7.7, footprint * 0.43)
        tex *= 0.55 + 0.45 * tex2
        ndl = nrm @ self.sun
        leaf = mat == textures.LEAF
        ndl = np.where(leaf, (ndl + 0.35) / 1.35, ndl)  # foliage: light wraps (translucency)
        shade = farm.ambient * (0.45 + 0.55 * light) + farm.sun_strength * np.maximum(ndl, 0.0) * light
        col = color * (tex * shade)[:, None]
        haze = (1.0 - np.exp(-dist / HAZE_DISTANCE))[:, None]
        col = col * (1.0 - haze) + SKY_HORIZON * haze
        rgb = np.empty((len(t), 3), np.float32)
        rgb[idx] = col
        labels = np.full(len(t), SKY_ID, np.uint8)
        labels[idx] = cls
        miss = np.flatnonzero(~hit)
        if len(miss):
            rgb[miss] = self._sky(dirs[miss])
        return rgb, labels

    def _sky(self, d: np.ndarray) -> np.ndarray:
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        e = np.clip(d @ self.up, 0.0, 1.0)
        base = SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * np.sqrt(e)[:, None]
        ez = np.maximum(e, 0.03)
        mat = np.full(len(d), textures.CLOUD, np.uint8)
        cloud = self.atlas.sample(mat, d[:, 0] / ez * 0.5, d[:, 1] / ez * 0.5, np.full(len(d), 0.004) / ez)
        cloud *= np.clip(e * 6.0, 0.0, 1.0)
        sun_glow = np.clip(d @ self.sun, 0.0, 1.0) ** 32
        return (
            base * (1.0 - cloud[:, None])
            + np.array([0.95, 0.95, 0.97], np.float32) * cloud[:, None]
            + 0.4 * sun_glow[:, None]
        )

    def _sensor(self, img: np.ndarray) -> np.ndarray:
        """Optics and sensor: blur, exposure, gamma, noise, 8-bit BGR."""
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        srgb = np.power(np.clip(img * self.exposure, 0.0, 1.0), 1.0 / 2.2) * 255.0
        if self.noise > 0:
            srgb += self.rng.normal(0.0, self.noise, srgb.shape).astype(np.float32)
        return np.clip(srgb + 0.5, 0, 255).astype(np.uint8)[:, :, ::-1].copy()
