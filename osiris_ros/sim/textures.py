"""Procedural, world-anchored surface textures for the farm renderer.

Each material has a periodic grey-level detail tile (mean 1) that modulates the surface colour. Tiles
are fractal noise made by shaping the spectrum of white noise (periodic by construction, power ~ 1/f^beta)
plus material structure drawn with OpenCV: overlapping leaves for foliage, blades for grass, pebbles
for soil and tracks, grain for wood. Every tile has a mip pyramid; the renderer samples the level
whose texel matches the pixel footprint (no aliasing, so left and right views agree, which stereo
matching needs) and multiplies two samples at incommensurate scales so the pattern does not repeat.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Material ids (texture ids), shared by farm.py (per-face) and renderer.py.
SOIL, PATH, GRASS, LEAF, FRUIT, WOOD, CLOUD = range(7)
MATERIAL_NAMES = ("soil", "path", "grass", "leaf", "fruit", "wood", "cloud")
GROUND = 255  # face material of the ground mesh: the ground class raster decides soil/path/grass

TILE = 512


@dataclass
class TextureAtlas:
    """Mip pyramids of all material tiles in one flat buffer (one gather per lookup)."""

    buffer: np.ndarray  # float32, all levels of all materials concatenated
    offsets: np.ndarray  # (n_materials, n_levels) int64 start of each level
    sizes: np.ndarray  # (n_levels,) int64 tile side of each level
    texel: np.ndarray  # (n_materials,) float32 metres per level-0 texel

    @property
    def levels(self) -> int:
        return len(self.sizes)

    def sample(self, material: np.ndarray, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Trilinear-in-level, nearest-in-texel lookup at world coordinates (u, v) metres.

        `footprint` is the pixel's size on the surface in metres; it picks the mip level.
        """
        texel = self.texel[material]
        lev = np.log2(np.maximum(footprint / texel, 1e-6))
        lev = np.clip(lev, 0.0, self.levels - 1.001)
        l0 = lev.astype(np.int64)
        frac = (lev - l0).astype(np.float32)
        a = self._fetch(material, l0, u / texel, v / texel)
        b = self._fetch(material, l0 + 1, u / texel, v / texel)
        return a + (b - a) * frac

    def _fetch(self, material: np.ndarray, level: np.ndarray, tu: np.ndarray, tv: np.ndarray) -> np.ndarray:
        size = self.sizes[level]
        scale = np.ldexp(1.0, -level)
        iu = np.floor(tu * scale).astype(np.int64) % size
        iv = np.floor(tv * scale).astype(np.int64) % size
        return self.buffer[self.offsets[material, level] + iv * size + iu]


def fractal_noise(rng: np.random.Generator, size: int, beta: float, aniso: float = 1.0) -> np.ndarray:
    """Periodic zero-mean unit-std noise with power spectrum ~ 1/f^beta (aniso stretches along u)."""
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt((fx * aniso) ** 2 + fy**2)
    f[0, 0] = 1.0
    spec = np.fft.rfft2(white) / f ** (beta / 2.0)
    spec[0, 0] = 0.0
    out = np.fft.irfft2(spec, s=(size, size))
    return (out / out.std()).astype(np.float32)


def _wrap_draw(img: np.ndarray, draw) -> np.ndarray:
    """Draw on a 3x3 tiled canvas and fold it back so shapes wrap around the tile edges."""
    s = img.shape[0]
    big = np.tile(img, (3, 3))
    draw(big, s)
    return big[s : 2 * s, s : 2 * s].copy()


def _leaf_tile(rng: np.random.Generator) -> np.ndarray:
    img = (0.55 + 0.15 * fractal_noise(rng, TILE, 2.0)).astype(np.float32)

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(2600):
            c = (int(rng.uniform(s, 2 * s)), int(rng.uniform(s, 2 * s)))
            axes = (int(rng.uniform(5, 12)), int(rng.uniform(2.5, 6)))
            shade = float(rng.uniform(0.35, 1.45))
            cv2.ellipse(big, c, axes, float(rng.uniform(0, 180)), 0, 360, shade, -1, cv2.LINE_AA)
            if rng.random() < 0.5:  # midrib
                cv2.ellipse(big, c, (axes[0], 0), 0, 0, 360, shade * 1.15, 1, cv2.LINE_AA)

    img = _wrap_draw(img, draw)
    return img + 0.08 * fractal_noise(rng, TILE, 0.5)


def _grass_tile(rng: np.random.Generator) -> np.ndarray:
    img = (0.8 + 0.2 * fractal_noise(rng, TILE, 2.2)).astype(np.float32)

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(9000):
            x, y = rng.uniform(s, 2 * s, 2)
            ang = rng.uniform(0, np.pi)
            ln = rng.uniform(6, 18)
            p2 = (int(x + ln * np.cos(ang)), int(y + ln * np.sin(ang)))
            cv2.line(big, (int(x), int(y)), p2, float(rng.uniform(0.45, 1.6)), 1, cv2.LINE_AA)

    return _wrap_draw(img, draw)


def _pebbles(rng: np.random.Generator, img: np.ndarray, n: int, rmax: float) -> np.ndarray:
    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(n):
            c = (int(rng.uniform(s, 2 * s)), int(rng.uniform(s, 2 * s)))
            r = int(rng.uniform(1, rmax))
            cv2.circle(big, c, r, float(rng.uniform(0.55, 1.6)), -1, cv2.LINE_AA)

    return _wrap_draw(img, draw)


def _soil_tile(rng: np.random.Generator) -> np.ndarray:
    img = 1.0 + 0.22 * fractal_noise(rng, TILE, 2.0) + 0.12 * fractal_noise(rng, TILE, 0.8)
    return _pebbles(rng, img.astype(np.float32), 1500, 4)


def _path_tile(rng: np.random.Generator) -> np.ndarray:
    img = 1.0 + 0.18 * fractal_noise(rng, TILE, 2.2) + 0.1 * fractal_noise(rng, TILE, 1.0)
    return _pebbles(rng, img.astype(np.float32), 2500, 3)


def _wood_tile(rng: np.random.Generator) -> np.ndarray:
    return 1.0 + 0.25 * fractal_noise(rng, TILE, 2.0, aniso=8.0) + 0.1 * fractal_noise(rng, TILE, 1.0)


def _fruit_tile(rng: np.random.Generator) -> np.ndarray:
    return 1.0 + 0.12 * fractal_noise(rng, TILE, 1.5)


def _cloud_tile(rng: np.random.Generator) -> np.ndarray:
    """Cloud cover in [0, 1] (0 = clear sky); not mean-normalised (see build_atlas)."""
    n = fractal_noise(rng, TILE, 3.2) + 0.35 * fractal_noise(rng, TILE, 1.8)
    return np.clip((n - 0.4) / 1.6, 0.0, 1.0)


# metres per level-0 texel of each material, in material-id order (clouds: units of cloud height)
TEXEL_SIZE = (0.004, 0.004, 0.003, 0.0025, 0.001, 0.002, 0.01)
_MAKERS = (_soil_tile, _path_tile, _grass_tile, _leaf_tile, _fruit_tile, _wood_tile, _cloud_tile)


def build_atlas(seed: int, levels: int = 7) -> TextureAtlas:
    """All material tiles with `levels` mip levels each, deterministic for `seed`."""
    rng = np.random.default_rng(seed)
    sizes = np.array([TILE >> k for k in range(levels)], dtype=np.int64)
    chunks, offsets, pos = [], np.zeros((len(_MAKERS), levels), dtype=np.int64), 0
    for m, make in enumerate(_MAKERS):
        tile = make(rng).astype(np.float32)
        if m != CLOUD:
            tile = np.clip(tile, 0.05, None)
            tile /= tile.mean()
        for k in range(levels):
            offsets[m, k] = pos
            chunks.append(tile.ravel())
            pos += tile.size
            if k + 1 < levels:
                tile = cv2.resize(
                    tile, (tile.shape[1] // 2, tile.shape[0] // 2), interpolation=cv2.INTER_AREA
                )
    return TextureAtlas(
        np.concatenate(chunks).astype(np.float32), offsets, sizes, np.asarray(TEXEL_SIZE, dtype=np.float32)
    )
