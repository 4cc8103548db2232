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
    frame = StereoRenderer(farm).render(T_odom_left)    # StereoFrame: left, right (BGR uint8), depth,
        # labels (left view), right_depth, right_labels (right view)

Rendering is one ray cast per pixel (left and right rays in one call; rays have optical z = 1 so the
hit parameter is the z-depth). Shading: per-face base colour x world-anchored mip-mapped texture
(two incommensurate scales) x (ambient + Lambert sun term) with sun shadows baked at generation,
distance haze, a procedural sky with clouds, then sensor effects (optional motion blur, slight
optical blur, exposure gain, gamma, independent per-camera noise). Motion blur averages the image
sampled along each pixel's flow over the exposure (flow of its 3-D point under the camera motion,
occlusions ignored; sky at infinity), the usual image-space approximation of a moving shutter.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from osiris_ros.sim import textures
from osiris_ros.sim.camera import StereoCamera, T_left_right, pixel_rays
from osiris_ros.sim.farm import GRASS_ID, PATH_ID, SKY_ID, SOIL_ID, Farm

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
SKY_ZENITH = np.array([0.18, 0.32, 0.62], np.float32)
SKY_HORIZON = np.array([0.62, 0.70, 0.80], np.float32)
CLOUD_RGB = np.array([0.95, 0.95, 0.97], np.float32)
HAZE_DISTANCE = 350.0  # m, e-folding distance of atmospheric haze
GROUND_EDGE_JITTER = 0.1  # m per unit of grass-texture contrast


@dataclass
class StereoFrame:
    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray  # (H, W, 3) uint8 BGR
    depth: np.ndarray  # (H, W) float32 left z-depth, NaN = no hit
    labels: np.ndarray  # (H, W) uint8 left semantic class
    right_depth: np.ndarray  # (H, W) float32 right z-depth, NaN = no hit
    right_labels: np.ndarray  # (H, W) uint8 right semantic class


def _fill_rays(rays: np.ndarray, dirs_cam: np.ndarray, T: np.ndarray) -> None:
    """rays[:, :3] = camera origin, rays[:, 3:] = directions rotated into odom (cv2 SIMD transform)."""
    rays[:, :3] = T[:3, 3]
    rays[:, 3:] = cv2.transform(dirs_cam.reshape(-1, 1, 3), T[:3, :3]).reshape(-1, 3)


def _cast(scene: o3d.t.geometry.RaycastingScene, rays: np.ndarray, nthreads: int) -> tuple[np.ndarray, ...]:
    out = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)
    return out["t_hit"].numpy(), out["primitive_ids"].numpy()


def _farm_xy(farm: Farm, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = farm.T_farm_odom.astype(np.float32)
    return (
        T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3],
        T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3],
    )


def ground_lookup(
    farm: Farm, x: np.ndarray, y: np.ndarray, z: np.ndarray, dist_over_f: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(class, light, tint) of ground hit points (odom x, y, z); `dist_over_f` = distance / fx.

    The raster is looked up at a position jittered by a world-anchored, mip-mapped grass texture
    (GROUND_EDGE_JITTER m), so class borders are ragged like real grass edges instead of showing
    raster cells; the same function serves the stereo and the ground-truth renderers.
    """
    atlas = textures.build_atlas(farm.texture_seed)
    mat = np.full(len(x), textures.GRASS, np.uint8)
    j = atlas.sample(mat, 0.5 * x + 3.3, 0.5 * y + 1.7, 0.5 * dist_over_f, blend=False) - 1.0
    j *= GROUND_EDGE_JITTER
    return farm.raster.lookup(*_farm_xy(farm, x + j, y - j, z))


def render_ground_truth(
    farm: Farm,
    T_odom_cam_optical: np.ndarray,
    camera,
    nthreads: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth (depth float32 HxW metres NaN = no hit, labels uint8 HxW) for one camera pose."""
    T = np.asarray(T_odom_cam_optical, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_odom_cam_optical: expected a 4x4 matrix, got shape {T.shape}")
    h, w = int(camera.height), int(camera.width)
    rays = np.empty((h * w, 6), np.float32)
    _fill_rays(rays, pixel_rays(w, h, np.asarray(camera.K)), T)
    t, prim = _cast(farm.scene, rays, nthreads)
    hit = np.flatnonzero(np.isfinite(t))
    labels = np.full(t.shape, SKY_ID, np.uint8)
    f = np.take(prim, hit)
    cls = np.take(farm.face_class, f)
    g = np.flatnonzero(np.take(farm.face_material, f) == textures.GROUND)
    if len(g):
        r = np.take(rays, hit[g], axis=0)
        th = np.take(t, hit[g])
        p = r[:, :3] + th[:, None] * r[:, 3:]
        dist_f = th * np.linalg.norm(r[:, 3:], axis=1) / np.float32(camera.K[0][0])
        cls[g] = ground_lookup(farm, p[:, 0], p[:, 1], p[:, 2], dist_f.astype(np.float32))[0]
    labels[hit] = cls
    depth = np.where(np.isfinite(t), t, np.nan).astype(np.float32)
    return depth.reshape(h, w), labels.reshape(h, w)


class StereoRenderer:
    """Photo-like stereo pairs + the ground truth of both views of a farm for a rectified stereo camera."""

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
        self.atlas = textures.build_atlas(farm.texture_seed)
        self.dirs = pixel_rays(self.camera.width, self.camera.height, self.camera.K)
        self.xn, self.yn = np.ascontiguousarray(self.dirs[:, 0]), np.ascontiguousarray(self.dirs[:, 1])
        self.dlen = np.sqrt(self.xn**2 + self.yn**2 + 1.0).astype(np.float32)  # ray length per unit z
        n = len(self.dirs)
        self.rays = np.empty((2 * n, 6), np.float32)
        tri = farm.vertices[farm.faces].astype(np.float32)
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        # per-face records, gathered once per hit: float (r, g, b, light, normal, -), uint8 (mat, cls, axis)
        # (the last float's 4 bytes hold the uint8s: one 32-byte record per face, one gather per pixel)
        self.face_rec = np.zeros((len(nrm), 8), np.float32)
        self.face_rec[:, :3] = farm.face_color
        self.face_rec[:, 3] = farm.face_light / 255.0
        self.face_rec[:, 4:7] = nrm
        packed = self.face_rec.view(np.uint8).reshape(len(nrm), 32)
        packed[:, 28] = farm.face_material
        packed[:, 29] = farm.face_class
        packed[:, 30] = np.abs(nrm).argmax(axis=1)
        self.up = farm.T_odom_farm[:3, 2].astype(np.float32)  # farm z (gravity up) in odom
        self.sun = farm.sun_direction.astype(np.float32)
        self.gamma_lut = (np.power(np.linspace(0.0, 1.0, 4096), 1.0 / 2.2) * 255.0).astype(np.float32)
        self.seed = seed
        self.frames = 0
        # sensor noise: windows of one long Gaussian buffer, offset chosen per frame and camera
        size = self.camera.height * self.camera.width * 3
        self.noise_bank = np.random.default_rng(seed).standard_normal(
            4 * size, dtype=np.float32
        ) * np.float32(noise)
        self.pool = ThreadPoolExecutor(
            max_workers=2
        )  # shade left and right concurrently (numpy frees the GIL)
        _ = farm.scene  # build the BVH now

    def render(
        self, T_odom_left: np.ndarray, motion: np.ndarray | None = None, exposure: float | None = None
    ) -> StereoFrame:
        """Render left and right images (one ray cast) and the ground truth of both.

        `motion`: 4x4 pose of the left camera half an exposure later, in the current left camera
        frame (motion blur over [-motion, +motion]); `exposure`: gain of this frame (default: the
        renderer's).
        """
        cam = self.camera
        gain = self.exposure if exposure is None else float(exposure)
        n = len(self.dirs)
        T_l = np.asarray(T_odom_left, dtype=np.float64)
        poses = (T_l, T_l @ T_left_right(cam.baseline))
        for k, T in enumerate(poses):
            _fill_rays(self.rays[k * n : (k + 1) * n], self.dirs, T)
        t, prim = _cast(self.farm.scene, self.rays, self.nthreads)
        h, w = cam.height, cam.width

        def camera_image(k: int) -> tuple[np.ndarray, np.ndarray]:
            sl = slice(k * n, (k + 1) * n)
            rgb, labels = self._shade(t[sl], prim[sl], poses[k])
            img = cv2.merge([c.reshape(h, w) for c in rgb])
            if motion is not None:
                T_lr = T_left_right(cam.baseline)
                img = self._motion_blur(img, t[sl], motion if k == 0 else np.linalg.inv(T_lr) @ motion @ T_lr)
            return self._sensor(img, (self.seed, self.frames, k), gain), labels

        (left, labels), (right, right_labels) = self.pool.map(camera_image, (0, 1))
        self.frames += 1
        depth = np.where(np.isfinite(t), t, np.nan).astype(np.float32).reshape(2, h, w)
        return StereoFrame(left, right, depth[0], labels.reshape(h, w), depth[1], right_labels.reshape(h, w))

    def _shade(self, t: np.ndarray, prim: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planar linear RGB (3, N) and class ids (N,) of one camera's pixels (pose T, hits t, prim).

        Every pixel is shaded (misses with face 0, then overwritten by the sky): at 70-90 % hits
        this is cheaper than compacting the hit pixels.
        """
        farm = self.farm
        hit = np.isfinite(t)
        th = np.where(hit, t, np.float32(0.0))
        f = np.where(hit, prim, np.uint32(0))
        R = T[:3, :3].astype(np.float32)
        o = T[:3, 3].astype(np.float32)
        xn, yn = self.xn, self.yn
        dx = R[0, 0] * xn + R[0, 1] * yn + R[0, 2]
        dy = R[1, 0] * xn + R[1, 1] * yn + R[1, 2]
        dz = R[2, 0] * xn + R[2, 1] * yn + R[2, 2]
        px, py, pz = o[0] + th * dx, o[1] + th * dy, o[2] + th * dz
        rec = np.take(self.face_rec, f, axis=0)
        ff = np.ascontiguousarray(rec[:, :7].T)  # (7, N)
        rec_u8 = rec.view(np.uint8).reshape(len(f), 32)
        mat, cls, axis = (np.ascontiguousarray(rec_u8[:, 28 + i]) for i in range(3))
        col, light = ff[:3], ff[3]
        dist = th * self.dlen
        g = np.flatnonzero(hit & (mat == textures.GROUND))
        if len(g):
            gcls, glight, gtint = ground_lookup(
                farm, px[g], py[g], pz[g], dist[g] / np.float32(self.camera.fx)
            )
            cls[g] = gcls
            mat[g] = _GROUND_TEX[gcls]
            col[:, g] = _GROUND_RGB[gcls].T * (gtint.astype(np.float32) * (1.0 / 128.0))
            light[g] = glight.astype(np.float32) * (1.0 / 255.0)
            axis[g] = 2
        nx, ny, nz = ff[4], ff[5], ff[6]
        dn = nx * dx + ny * dy + nz * dz
        footprint = dist / (self.camera.fx * np.maximum(np.abs(dn) / self.dlen, 0.2))
        u = np.where(axis == 0, py, px)
        v = np.where(axis == 2, py, pz)
        tex = self.atlas.sample(mat, u, v, footprint)
        tex2 = self.atlas.sample(
            mat, 0.37 * u + 0.21 * v + 13.1, 0.37 * v - 0.21 * u + 7.7, footprint * 0.43, blend=False
        )
        tex *= 0.55 + 0.45 * tex2
        # Lambert term with the normal turned towards the camera; foliage light wraps (translucency)
        ndl = -np.sign(dn) * (nx * self.sun[0] + ny * self.sun[1] + nz * self.sun[2])
        ndl = np.where(mat == textures.LEAF, (ndl + 0.35) * (1 / 1.35), ndl)
        shade = farm.ambient * (0.45 + 0.55 * light) + farm.sun_strength * np.maximum(ndl, 0.0) * light
        haze = 1.0 - np.exp(dist * (-1.0 / HAZE_DISTANCE))
        k = tex * shade * (1.0 - haze)
        rgb = np.empty((3, len(t)), np.float32)
        for c in range(3):
            rgb[c] = col[c] * k + SKY_HORIZON[c] * haze
        labels = np.where(hit, cls, np.uint8(SKY_ID))
        miss = np.flatnonzero(~hit)
        if len(miss):
            rgb[:, miss] = self._sky(np.stack([dx[miss], dy[miss], dz[miss]]))
        return rgb, labels

    def _sky(self, d: np.ndarray) -> np.ndarray:
        """Planar RGB (3, M) of sky directions d (3, M): gradient by elevation, clouds, sun glow."""
        inv = 1.0 / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        up, sun = self.up, self.sun
        e = np.clip((d[0] * up[0] + d[1] * up[1] + d[2] * up[2]) * inv, 0.0, 1.0)
        ez = np.maximum(e, 0.03)
        mat = np.full(len(e), textures.CLOUD, np.uint8)
        scale = 0.5 * inv / ez
        cloud = self.atlas.sample(mat, d[0] * scale, d[1] * scale, 0.004 / ez, blend=False)
        cloud *= np.clip(e * 6.0, 0.0, 1.0)
        glow = 0.4 * np.clip((d[0] * sun[0] + d[1] * sun[1] + d[2] * sun[2]) * inv, 0.0, 1.0) ** 32
        se = np.sqrt(e)
        out = np.empty((3, len(e)), np.float32)
        for c in range(3):
            base = SKY_HORIZON[c] + (SKY_ZENITH[c] - SKY_HORIZON[c]) * se
            out[c] = base + (CLOUD_RGB[c] - base) * cloud + glow
        return out

    def _motion_blur(
        self, img: np.ndarray, t: np.ndarray, motion: np.ndarray, max_samples: int = 9
    ) -> np.ndarray:
        """Mean of the image sampled along each pixel's flow to the camera pose `motion` and back."""
        cam = self.camera
        z = np.where(np.isfinite(t), t, 1e4).astype(np.float32)
        pts = np.stack([self.xn * z, self.yn * z, z], axis=1)
        M = np.linalg.inv(np.asarray(motion, float)).astype(np.float32)  # current -> moved camera
        q = pts @ M[:3, :3].T + M[:3, 3]
        qz = np.maximum(q[:, 2], 1e-3)
        fu = (cam.fx * q[:, 0] / qz + cam.cx) - (cam.fx * self.xn + cam.cx)
        fv = (cam.fy * q[:, 1] / qz + cam.cy) - (cam.fy * self.yn + cam.cy)
        fu = fu.reshape(cam.height, cam.width).astype(np.float32)
        fv = fv.reshape(cam.height, cam.width).astype(np.float32)
        n = int(np.clip(np.ceil(2 * np.sqrt(fu**2 + fv**2).max()), 1, max_samples))
        if n <= 1:
            return img
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float32), np.arange(cam.height, dtype=np.float32))
        out = np.zeros_like(img)
        for a in np.linspace(-1.0, 1.0, n, dtype=np.float32):
            out += cv2.remap(img, u + a * fu, v + a * fv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out * np.float32(1.0 / n)

    def _sensor(self, img: np.ndarray, noise_key: tuple[int, int, int], gain: float = 1.0) -> np.ndarray:
        """Optics and sensor: blur, exposure gain, gamma (LUT), noise (seeded by `noise_key`), 8-bit BGR."""
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        if gain != 1.0:
            img = img * np.float32(gain)
        lut_idx = np.clip(img * 4095.0, 0, 4095).astype(np.int16)
        srgb = np.take(self.gamma_lut, lut_idx)
        if self.noise > 0:
            off = int(np.random.default_rng(noise_key).integers(0, len(self.noise_bank) - srgb.size))
            srgb += self.noise_bank[off : off + srgb.size].reshape(srgb.shape)
        return cv2.cvtColor(np.clip(srgb + 0.5, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
