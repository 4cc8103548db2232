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
from functools import lru_cache

import cv2
import numpy as np

# Material ids (texture ids), shared by farm.py (per-face) and renderer.py.
SOIL, PATH, GRASS, LEAF, FRUIT, WOOD, CLOUD = range(7)
MATERIAL_NAMES = ("soil", "path", "grass", "leaf", "fruit", "wood", "cloud")
GROUND = 255  # face material of the ground mesh: the ground class raster decides soil/path/grass

TILE = 512


@dataclass(frozen=True)
class TextureVariant:
    """Shape parameters of the procedural tiles (1.0 = the default look of every profile).

    The segmentation training data draws these per farm (domain randomisation of textures, issue 8);
    a held-out style uses values outside the training ranges. ``None`` in :func:`build_atlas` is the
    default look, so farms rendered without a variant are unchanged.
    """

    leaf_size: float = 1.0  # scale of the leaf ellipses
    leaf_count: float = 1.0  # scale of the number of leaves per tile
    leaf_elongation: float = 1.0  # length / width of a leaf relative to the default (~2)
    blade_length: float = 1.0  # grass blade length scale
    grain_size: float = 1.0  # soil / track clod and pebble size scale
    grain_count: float = 1.0  # soil / track clod and pebble count scale


DEFAULT_VARIANT = TextureVariant()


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

    def sample(
        self, material: np.ndarray, u: np.ndarray, v: np.ndarray, footprint: np.ndarray, blend: bool = True
    ) -> np.ndarray:
        """Mip-mapped nearest-texel lookup at world coordinates (u, v) metres.

        `footprint` (the pixel's size on the surface, metres) picks the mip level; with `blend` the
        two nearest levels are mixed (trilinear in level), else the nearest level is used.
        """
        inv_texel = np.take(self.inv_texel, material)
        lev = np.log2(np.maximum(footprint * inv_texel, np.float32(1e-6)))
        np.clip(lev, 0.0, self.levels - 1.001, out=lev)
        tu, tv = u * inv_texel, v * inv_texel
        if not blend:
            return self._fetch(material, (lev + 0.5).astype(np.int32), tu, tv)
        l0 = lev.astype(np.int32)
        frac = lev - l0.astype(np.float32)
        a = self._fetch(material, l0, tu, tv)
        b = self._fetch(material, l0 + 1, tu, tv)
        return a + (b - a) * frac

    def _fetch(self, material: np.ndarray, level: np.ndarray, tu: np.ndarray, tv: np.ndarray) -> np.ndarray:
        key = material.astype(np.int32) * self.levels + level
        mask = np.take(self.masks, level)  # tile sides are powers of two
        scale = np.take(self.scales, level)
        iu = (tu * scale).astype(np.int32) & mask
        iv = (tv * scale).astype(np.int32) & mask
        return np.take(self.buffer, np.take(self.offsets32, key) + iv * (mask + 1) + iu)

    def __post_init__(self) -> None:
        self.inv_texel = (1.0 / self.texel).astype(np.float32)
        self.masks = (self.sizes - 1).astype(np.int32)
        self.scales = np.ldexp(np.float32(1.0), -np.arange(len(self.sizes), dtype=np.int32)).astype(
            np.float32
        )
        self.offsets32 = self.offsets.ravel().astype(np.int32)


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
    draw(big, s)  # shapes are centred in the middle tile; parts spilling out are folded back
    out = big[s : 2 * s, s : 2 * s].copy()
    for i in range(3):
        for j in range(3):
            if (i, j) != (1, 1):
                tile = big[i * s : (i + 1) * s, j * s : (j + 1) * s]
                changed = tile != img
                out[changed] = tile[changed]
    return out


def _leaf_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    img = (0.55 + 0.15 * fractal_noise(rng, TILE, 2.0)).astype(np.float32)
    size, el = var.leaf_size, np.sqrt(var.leaf_elongation)

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(int(2600 * var.leaf_count)):
            c = (int(rng.uniform(s, 2 * s)), int(rng.uniform(s, 2 * s)))
            axes = (
                max(int(rng.uniform(5, 12) * size * el), 1),
                max(int(rng.uniform(2.5, 6) * size / el), 1),
            )
            shade = float(rng.uniform(0.35, 1.45))
            cv2.ellipse(big, c, axes, float(rng.uniform(0, 180)), 0, 360, shade, -1, cv2.LINE_AA)
            if rng.random() < 0.5:  # midrib
                cv2.ellipse(big, c, (axes[0], 0), 0, 0, 360, shade * 1.15, 1, cv2.LINE_AA)

    img = _wrap_draw(img, draw)
    return img + 0.08 * fractal_noise(rng, TILE, 0.5)


def _grass_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    """Dense blades (bright, 2-3 texels wide) over dark gaps, with clump-scale variation."""
    img = (0.3 + 0.08 * fractal_noise(rng, TILE, 1.2)).astype(np.float32)

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(14000):
            x, y = rng.uniform(s, 2 * s, 2)
            ang = rng.uniform(0, np.pi)
            ln = rng.uniform(8, 26) * var.blade_length
            p2 = (int(x + ln * np.cos(ang)), int(y + ln * np.sin(ang)))
            cv2.line(
                big, (int(x), int(y)), p2, float(rng.uniform(0.5, 1.9)), int(rng.integers(1, 4)), cv2.LINE_AA
            )

    img = _wrap_draw(img, draw)
    return img * (1.0 + 0.3 * fractal_noise(rng, TILE, 1.6))


def _pebbles(rng: np.random.Generator, img: np.ndarray, n: int, rmax: float) -> np.ndarray:
    """Small bright / dark grains."""

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(n):
            c = (int(rng.uniform(s, 2 * s)), int(rng.uniform(s, 2 * s)))
            r = int(rng.uniform(1, rmax))
            cv2.circle(big, c, r, float(rng.uniform(0.45, 1.7)), -1, cv2.LINE_AA)

    return _wrap_draw(img, draw)


def _clods(rng: np.random.Generator, img: np.ndarray, n: int, rmin: float, rmax: float) -> np.ndarray:
    """Lit stones / soil clods: discs with a bright sunward half and a dark cast side."""

    def draw(big: np.ndarray, s: int) -> None:
        for _ in range(n):
            c = np.array([rng.uniform(s, 2 * s), rng.uniform(s, 2 * s)])
            r = rng.uniform(rmin, rmax)
            shade = float(rng.uniform(0.7, 1.5))
            cv2.circle(big, (int(c[0] + r * 0.35), int(c[1] + r * 0.35)), int(r), 0.25, -1, cv2.LINE_AA)
            cv2.circle(big, (int(c[0]), int(c[1])), int(r), shade, -1, cv2.LINE_AA)
            cv2.circle(
                big,
                (int(c[0] - r * 0.3), int(c[1] - r * 0.3)),
                max(int(r * 0.45), 1),
                shade * 1.3,
                -1,
                cv2.LINE_AA,
            )

    return _wrap_draw(img, draw)


def _grains(rng: np.random.Generator, img: np.ndarray, var: TextureVariant, clods: tuple, pebbles: int):
    """Clods (count, rmin, rmax) then pebbles, scaled by the variant's grain size and count."""
    n, rmin, rmax = clods
    g, c = var.grain_size, var.grain_count
    img = _clods(rng, img.astype(np.float32), int(n * c), rmin * g, rmax * g)
    return _pebbles(rng, img, int(pebbles * c), max(3 * g, 1.5))


def _soil_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    img = 0.9 + 0.3 * fractal_noise(rng, TILE, 1.6) + 0.12 * fractal_noise(rng, TILE, 0.6)
    return _grains(rng, img, var, (900, 2, 9), 1500)


def _path_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    img = 1.0 + 0.22 * fractal_noise(rng, TILE, 1.6) + 0.1 * fractal_noise(rng, TILE, 0.6)
    return _grains(rng, img, var, (1400, 1.5, 6), 2500)


def _wood_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    return 1.0 + 0.25 * fractal_noise(rng, TILE, 2.0, aniso=8.0) + 0.1 * fractal_noise(rng, TILE, 1.0)


def _fruit_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    return 1.0 + 0.12 * fractal_noise(rng, TILE, 1.5)


def _cloud_tile(rng: np.random.Generator, var: TextureVariant = DEFAULT_VARIANT) -> np.ndarray:
    """Cloud cover in [0, 1] (0 = clear sky); not mean-normalised (see build_atlas)."""
    n = fractal_noise(rng, TILE, 3.2) + 0.35 * fractal_noise(rng, TILE, 1.8)
    return np.clip((n - 0.4) / 1.6, 0.0, 1.0)


# metres per level-0 texel of each material, in material-id order (clouds: units of cloud height)
TEXEL_SIZE = (0.004, 0.004, 0.004, 0.0025, 0.001, 0.002, 0.01)
_MAKERS = (_soil_tile, _path_tile, _grass_tile, _leaf_tile, _fruit_tile, _wood_tile, _cloud_tile)


@lru_cache(maxsize=4)
def build_atlas(seed: int, levels: int = 7, variant: TextureVariant | None = None) -> TextureAtlas:
    """All material tiles with `levels` mip levels each, deterministic for `seed` (and `variant`)."""
    rng = np.random.default_rng(seed)
    var = variant or DEFAULT_VARIANT
    sizes = np.array([TILE >> k for k in range(levels)], dtype=np.int64)
    chunks, offsets, pos = [], np.zeros((len(_MAKERS), levels), dtype=np.int64), 0
    for m, make in enumerate(_MAKERS):
        tile = make(rng, var).astype(np.float32)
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
