"""The ``vegetation`` backend: no model at all, so it runs on any farm.

Colour: the excess-green index ExG = 2g - r - b on chromatic coordinates (Woebbecke et al. 1995)
thresholded by Otsu's method (Otsu 1979), the threshold kept at least ``min_exg`` so that an image
without vegetation is not split in two. Geometry, when the keyframe has depth: the pixels are
back-projected, a ground plane is fitted by RANSAC (Fischler & Bolles 1981) to the points whose
normal-free prior says "could be ground" (below the camera, plane tilt within 35 degrees of the
camera's down axis) and refined by least squares on its inliers. Then

* on the ground (height < ``ground_tolerance``): vegetation -> grass, bare -> path (both traversable);
* above it: vegetation -> plant, bare -> unknown (posts, trunks, objects cannot be told apart);
* no depth: above the plane's horizon, bright and not green -> sky; below it -> ground as above
  (beyond the stereo range); distant vegetation above the horizon -> unknown;
* no depth image or no plane found: colour only (vegetation -> plant, the rest -> soil, sky as above).
"""

from __future__ import annotations

import cv2
import numpy as np

from osiris_ros.perception.segmentation.base import SegmentationInput, require_image
from osiris_ros.perception.segmentation.prompts import PromptTable
from osiris_ros.semantics import CLASS_BY_NAME

UNKNOWN, SOIL, PATH, PLANT, SKY, GRASS = (
    CLASS_BY_NAME[n].id for n in ("unknown", "soil", "path", "plant", "sky", "grass")
)

HOLE_SPAN = 100  # px searched to the right of a depth hole for a measured neighbour


def excess_green(image_bgr: np.ndarray) -> np.ndarray:
    """ExG = 2g - r - b of chromatic coordinates (float32 in [-1, 2])."""
    f = image_bgr.astype(np.float32)
    s = f.sum(axis=2) + 1e-3
    return (2.0 * f[..., 1] - f[..., 2] - f[..., 0]) / s


def otsu_vegetation(image_bgr: np.ndarray, min_exg: float = 0.03) -> np.ndarray:
    """Boolean vegetation mask: ExG above max(Otsu threshold, ``min_exg``) — the baseline of issue 8."""
    exg = excess_green(image_bgr)
    scaled = np.clip((exg + 1.0) * (255.0 / 3.0), 0, 255).astype(np.uint8)
    t, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return exg > max(t * (3.0 / 255.0) - 1.0, min_exg)


def fit_ground_plane(
    points: np.ndarray,
    rng: np.random.Generator,
    iterations: int = 200,
    tolerance: float = 0.05,
    max_tilt_deg: float = 35.0,
) -> tuple[np.ndarray, float] | None:
    """RANSAC plane n.x + d = 0 (optical frame, n pointing up = -y side) or None if no support.

    ``points`` (N, 3) camera-frame candidates. Hypotheses tilted more than ``max_tilt_deg`` from the
    camera's up axis are rejected; the winner is refined by least squares (SVD) on its inliers."""
    if len(points) < 50:
        return None
    up = np.array([0.0, -1.0, 0.0])
    cos_tilt = np.cos(np.deg2rad(max_tilt_deg))
    tri = points[rng.integers(0, len(points), (iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n *= np.sign(n @ up)[:, None]
    ok &= n @ up > cos_tilt
    if not ok.any():
        return None
    n, tri = n[ok], tri[ok]
    d = -(n * tri[:, 0]).sum(axis=1)
    sub = points[rng.integers(0, len(points), min(len(points), 1500))]
    support = (np.abs(sub @ n.T + d) < tolerance).sum(axis=0)
    best = int(support.argmax())
    inl = points[np.abs(points @ n[best] + d[best]) < tolerance]
    if len(inl) < 30:
        return None
    c = inl.mean(axis=0)
    normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
    normal *= np.sign(normal @ up)
    if normal @ up < cos_tilt:
        return None
    return normal, float(-normal @ c)


def sky_mask(image_bgr: np.ndarray, vegetation: np.ndarray) -> np.ndarray:
    """Bright, unsaturated-or-blue, non-green pixels (candidates only: callers restrict to no-depth)."""
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    v = hsv[..., 2].astype(np.float32) / 255.0
    s = hsv[..., 1].astype(np.float32) / 255.0
    hue = hsv[..., 0]
    blue = (hue >= 90) & (hue <= 135)
    return ~vegetation & (v > 0.55) & ((s < 0.25) | blue)


class VegetationSegmenter:
    streams = ("left", "depth")

    def __init__(
        self,
        prompts: PromptTable,
        ground_tolerance: float = 0.15,
        min_exg: float = 0.03,
        max_range: float = 20.0,
        seed: int = 0,
    ) -> None:
        self.lut = prompts.lut()
        self.ground_tolerance = float(ground_tolerance)
        self.min_exg = float(min_exg)
        self.max_range = float(max_range)
        self.rng = np.random.default_rng(seed)
        self._ray_key: tuple | None = None

    def _rays(self, K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates x/z, y/z (float32 (H, W)), cached per camera."""
        key = (h, w, *K.ravel().tolist())
        if key != self._ray_key:
            u = ((np.arange(w, dtype=np.float64) - K[0, 2]) / K[0, 0]).astype(np.float32)
            v = ((np.arange(h, dtype=np.float64) - K[1, 2]) / K[1, 1]).astype(np.float32)
            self._rx, self._ry = np.broadcast_to(u, (h, w)).copy(), np.broadcast_to(v[:, None], (h, w)).copy()
            self._ray_key = key
        return self._rx, self._ry

    def segment(self, frame: SegmentationInput) -> np.ndarray:
        img = require_image(frame, "vegetation segmentation")
        h, w = img.shape[:2]
        veg = otsu_vegetation(img, self.min_exg)
        sky = sky_mask(img, veg)
        labels = np.where(veg, PLANT, SOIL).astype(np.uint8)
        depth = frame.depth
        if depth is None:
            top = np.zeros((h, w), bool)
            top[: h // 2] = True
            labels[sky & top] = SKY
            return self.lut[labels]
        if depth.shape != (h, w):
            raise ValueError(
                f"vegetation segmentation: depth {depth.shape} and image {(h, w)} differ in size"
            )
        rx, ry = self._rays(np.asarray(frame.camera.K, np.float64), h, w)
        z = np.where(
            np.isfinite(depth) & (depth > 0) & (depth < self.max_range), depth, np.float32(0)
        ).astype(np.float32, copy=False)
        valid = z > 0
        y = ry * z
        sel = np.flatnonzero((valid & (y > 0.2)).ravel())  # at least 0.2 m below the optical centre
        if len(sel) > 4000:
            sel = sel[self.rng.integers(0, len(sel), 4000)]
        zs = z.ravel()[sel]
        pts = np.stack([rx.ravel()[sel] * zs, y.ravel()[sel], zs], axis=1).astype(np.float64)
        plane = fit_ground_plane(pts, self.rng)
        if plane is None:
            labels[sky & ~valid] = SKY
            return self.lut[labels]
        n, d = plane
        nr = (n[0] * rx + n[1] * ry + n[2]).astype(np.float32)  # n . ray (ray z = 1)
        height = z * nr + np.float32(d)  # metres above the plane (valid pixels)
        below_horizon = nr * d < 0  # the pixel's ray meets the ground ahead (t = -d / n.r > 0)
        ground = np.where(valid, height < self.ground_tolerance, below_horizon)
        out = np.full((h, w), UNKNOWN, np.uint8)
        out[ground & veg] = GRASS
        out[ground & ~veg] = PATH
        out[~ground & veg & valid] = PLANT
        out[~valid & ~below_horizon & sky] = SKY
        # stereo holes (the left border, occlusions) in vegetation: take the nearest measured pixel to
        # the right in the row (within HOLE_SPAN px) - a plant there makes the hole plant, not grass
        holes = ~valid & veg
        if holes.any():
            cols = np.arange(w)
            nxt = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
            near = nxt < np.minimum(cols + HOLE_SPAN, w)
            above = ~ground[np.arange(h)[:, None], np.minimum(nxt, w - 1)]
            out[holes & near & above] = PLANT
        return self.lut[out]
