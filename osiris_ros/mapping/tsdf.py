"""Semantic TSDF (paper III-A, layer 1): depth + class images fused over keyframes.

Storage is open3d's ``VoxelBlockGrid`` (a hash map of 8^3-voxel blocks) with three attributes per
voxel: ``tsdf`` (truncated signed distance / truncation, in [-1, 1]), ``weight`` (accumulated
observation weight) and ``votes`` (one channel per semantic class: accumulated, weighted class votes;
the label of a voxel is its argmax, never the last class written).

Integration is projective (Curless & Levoy, SIGGRAPH 1996; KinectFusion, Newcombe et al. 2011):
every voxel of an allocated block in the camera's view is projected into the depth image, its signed
distance along the optical axis ``sdf = depth(u, v) - z_voxel`` updates the running weighted mean
``D' = (W D + w d) / (W + w)``, ``W' = min(W + w, max_weight)``. Voxels in front of the surface are
updated too (free space), so a surface made by a bad keyframe is carved away by later ones.

Weights, so that one bad keyframe does not make surface:

* per observation ``w = min(1, (full_weight_depth / z)^weight_exponent)``: stereo depth error grows
  with z^2 (voxblox's quadratic weighting, Oleynikova et al. IROS 2017, is exponent 2). Full weight
  up to 6 m: there the expected error of ZED 2i VGA stereo, z^2 sigma_d / (f B) with sigma_d 0.25 px
  (depth_node's ``disparity_noise_px``), reaches the truncation (0.3 m), so nearer observations land
  inside the band the TSDF averages over; with 3 m, a plant at 6-8 m seen by two keyframes never
  reached ``min_weight``;
* a voxel whose centre pixel has no depth (stereo leaves holes in far plants seen through gaps)
  reads the nearest pixel with depth inside its own image footprint (``footprint_fill`` of f s / 2z
  px): the voxel is that wide in the image, so the depth and class it reads are the voxel's own;
  a voxel whose centre ray meets a nearer surface (hidden at its centre) but whose footprint shows a
  surface within one voxel of its centre is partly visible, and reads that pixel (of 4 x 4 samples of
  the footprint, the depth nearest the voxel's): a far planting line is seen through the gaps of the
  near one in a window that moves ~0.8 m per keyframe, so by its centre ray a far voxel is seen by
  one keyframe where its footprint is seen by two or more (within the whole truncation band instead,
  the reads of voxels inside near bushes off their sides thickened the mesh by 0.15-0.2 m);
* a voxel is surface only once its weight reaches ``min_weight`` (more than one full observation by
  default), which :class:`~osiris_ros.mapping.mesh.BlockMesher` checks at all eight corners of a cube;
  with ``surface_views`` > 0 (2 by default) also an observed voxel within one voxel of one that the
  depth points of that many keyframes fell in (each voxel counts the keyframes whose pixels' 3D points
  land in it, as the evaluation's ``VisiblePlants`` counts a voxel seen: by its footprint). Through the
  moving gaps of a near line a far voxel's centre ray meets the far plant in one keyframe where its
  footprint sees it in two or more; one keyframe alone still never makes surface. Lock-step runs,
  0 -> 2: demo product (sgbm + learned) plants 78.1 / 96.9 -> 81.2 / 94.4 % found / correct, lines
  0.93 / 0.57 -> 0.94 / 0.57; vineyard product 73.4 / 98.3 -> 81.0 / 93.4 %, lines 0.99 / 0.82 ->
  0.94 / 1.00, rows 0.99 / 0.80 -> 0.95 / 1.00 (its new wrong plants are 0.5-0.9 m from wide vines seen
  in part); with exact inputs every estimate is within 0.5 m of a true plant, but the observed part's
  precision falls (96.1 -> 87.2 %: far-line plants that the truth's keyframes, chosen on the true
  trajectory, saw too little to count as observed); +15 CPU-ms per keyframe;
* class votes are weighted by the observation weight, by a tent ``1 - |sdf| / truncation`` (a voxel
  votes for the class of the surface it is on, not of one behind it) and by ``edge_vote_weight``
  within ``edge_margin_px`` of a depth discontinuity or a class boundary of the image, where stereo
  matching fattens foreground onto background and the two images disagree.

Only blocks within ``active_radius`` (horizontal) of the camera stay in the grid: :meth:`blocks_beyond`
lists the others, the mapper archives their mesh and :meth:`erase_blocks` drops them, so memory is
bounded by the active region however long the run.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from osiris_ros.semantics import CLASSES
from osiris_ros.settings import setting, validate

BLOCK_KEY_BITS = 20  # per axis, signed: +-2^19 blocks (+-419 km at 0.1 m voxels, 8^3 blocks)


@dataclass(frozen=True)
class TsdfConfig:
    """The semantic TSDF's parameters (lengths in metres; see the module docstring)."""

    voxel_size: float = setting(0.1, "m; TSDF voxel", lo=0, lo_open=True)
    block_resolution: int = setting(4, "voxels per block side (allocation unit)", lo=2, hi=16)
    truncation_voxels: float = setting(3.0, "voxels; truncation distance of the signed distance", lo=1)
    min_depth: float = setting(0.3, "m; nearer depth is not integrated", lo=0)
    max_depth: float = setting(8.0, "m; farther depth is not integrated", lo=0, lo_open=True)
    full_weight_depth: float = setting(6.0, "m; nearer observations get full weight (where stereo's expected "
                                       "error reaches the truncation)", lo=0, lo_open=True)
    weight_exponent: float = setting(1.0, "weight falls as (full_weight_depth / z)^exponent beyond", lo=0)
    min_weight: float = setting(1.2, "accumulated weight a voxel needs to be surface (> 1: never one "
                                     "keyframe)", lo=0)
    max_weight: float = setting(50.0, "cap of the accumulated weight (the map can still change)", lo=1)
    footprint_fill: float = setting(1.0, "a voxel without depth at its centre pixel reads the nearest depth "
                                    "within this share of its half footprint, f s / 2z px, and one hidden at "
                                    "its centre a surface there within a voxel of it (0: off)", lo=0, hi=1)
    surface_views: int = setting(2, "an observed voxel next to one the depth points of this many keyframes "
                                 "fell in (footprint, not centre ray) is surface below min_weight (0: off)",
                                 lo=0, hi=255)
    edge_margin_px: int = setting(3, "px; class votes near depth/class edges are down-weighted", lo=0)
    edge_vote_weight: float = setting(0.1, "vote weight near those edges", lo=0, hi=1)
    depth_edge_ratio: float = setting(0.08, "local depth range / depth that marks a discontinuity", lo=0,
                                      lo_open=True)
    active_radius: float = setting(12.0, "m; blocks farther (horizontally) are archived", lo=0, lo_open=True)
    num_classes: int = setting(len(CLASSES), "class-vote channels (the class table's size)", lo=1, hi=255)
    initial_blocks: int = setting(4096, "blocks allocated at start (the grid grows as needed)", lo=1)

    def __post_init__(self) -> None:
        validate(self)
        if not self.min_depth < self.max_depth:
            raise ValueError(f"TsdfConfig: expected min_depth < max_depth, got {self.min_depth}, "
                             f"{self.max_depth}")
        if self.max_weight < self.min_weight:
            raise ValueError(f"TsdfConfig: expected max_weight >= min_weight, got {self.max_weight}, "
                             f"{self.min_weight}")

    @property
    def truncation(self) -> float:
        return self.truncation_voxels * self.voxel_size

    @property
    def block_size(self) -> float:
        return self.voxel_size * self.block_resolution


def pack_block_keys(blocks: np.ndarray) -> np.ndarray:
    """(N,3) integer block coordinates -> int64 keys (20 signed bits per axis)."""
    b = np.asarray(blocks, dtype=np.int64).reshape(-1, 3) + (1 << (BLOCK_KEY_BITS - 1))
    return (b[:, 0] << (2 * BLOCK_KEY_BITS)) | (b[:, 1] << BLOCK_KEY_BITS) | b[:, 2]


def unpack_block_keys(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_block_keys`: (N,) int64 -> (N,3) int64 block coordinates."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    mask = (1 << BLOCK_KEY_BITS) - 1
    b = np.stack([(k >> (2 * BLOCK_KEY_BITS)) & mask, (k >> BLOCK_KEY_BITS) & mask, k & mask], axis=1)
    return b - (1 << (BLOCK_KEY_BITS - 1))


@dataclass(frozen=True)
class IntegrationStats:
    """What one keyframe changed: ``blocks`` (N,3) int32 coordinates of the blocks it updated."""

    blocks: np.ndarray
    voxels_updated: int
    pixels_used: int


def observation_weights(depth: np.ndarray, labels: np.ndarray,
                        config: TsdfConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (fusion weight, class-vote weight), both 0 where the depth is not usable."""
    c = config
    z = np.asarray(depth, np.float32)
    valid = (z >= max(c.min_depth, 1e-6)) & (z <= c.max_depth)  # False for NaN and inf
    far = np.where(valid, z, np.float32(0.0))  # the usable depth, 0 elsewhere
    w = np.zeros(z.shape, np.float32)
    np.divide(np.float32(c.full_weight_depth), far, out=w, where=valid)
    if c.weight_exponent != 1.0:
        np.power(w, np.float32(c.weight_exponent), out=w, where=valid)
    np.minimum(w, np.float32(1.0), out=w)
    if not (c.edge_margin_px > 0 and c.edge_vote_weight < 1):
        return w, w.copy()
    k = 2 * c.edge_margin_px + 1
    kernel = np.ones((k, k), np.uint8)
    # depth discontinuity: the local depth range exceeds depth_edge_ratio of the depth
    zmax = cv2.dilate(far, kernel)
    zmin = cv2.erode(np.where(valid, z, np.float32(1e9)), kernel)
    edge = (zmax - zmin) > np.float32(c.depth_edge_ratio) * np.maximum(far, np.float32(c.min_depth))
    lab = np.asarray(labels, np.uint8)
    edge |= cv2.dilate(lab, kernel) != cv2.erode(lab, kernel)  # class boundary
    edge &= valid
    return w, np.where(edge, w * np.float32(c.edge_vote_weight), w)


def majority(votes: np.ndarray) -> np.ndarray:
    """Class of the largest vote of each row of ``votes`` (N,C) (the first on a tie), 0 without votes."""
    return np.where(votes.max(axis=1) > 0, votes.argmax(axis=1), 0).astype(np.uint8)


def grow_by_one_voxel(mask: np.ndarray) -> np.ndarray:
    """``mask`` (3-D bool) grown by one voxel into its 26 neighbours: ``ndimage.binary_dilation(mask,
    np.ones((3, 3, 3)))`` (outside the array is False), done as the cube is, a product of three 1-D
    steps, each an OR of shifted slices. scipy's dilation tests the 27 offsets of every voxel: ~15x the
    time here (a U-turn keyframe's region, 0.9 M voxels: ~30 ms of the mesher's)."""
    out = mask.copy()
    for axis in range(3):
        step = out.copy()
        lo = tuple(slice(None, -1) if a == axis else slice(None) for a in range(3))
        hi = tuple(slice(1, None) if a == axis else slice(None) for a in range(3))
        out[hi] |= step[lo]
        out[lo] |= step[hi]
    return out


_VIEW_SPACING = 0.25
"""Largest spacing, in voxels, of the pixels :func:`_view_pixels` takes on a surface: a quarter, so that
a surface stereo left holes in still puts a point in every voxel it crosses."""


def _view_pixels(z_img: np.ndarray, f_voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of the pixels with depth (``z_img`` > 0) on a grid of stride 2^k (k <= 5) no more
    than :data:`_VIEW_SPACING` voxels apart on the surface at their depth (``f_voxel``: focal length [px]
    x voxel size [m]): all pixels of far surfaces, few of near ones."""
    return np.nonzero(z_img > _view_depths(z_img.shape, float(f_voxel) * _VIEW_SPACING))


@functools.lru_cache(maxsize=4)
def _view_depths(shape: tuple[int, int], f_spacing: float) -> np.ndarray:
    """Per pixel, the depth beyond which :func:`_view_pixels` takes it (``f_spacing``: focal length [px] x
    the spacing [m]): a pixel on the grid of stride 2^L (L: the fewer trailing zero bits of its row and
    column, at most 5) is taken where a stride of 2^(L+1) would space points more than that apart,
    z > f d / 2^(L+1) (any depth at L = 5)."""
    v, u = np.indices(shape)
    level = np.full(shape, 5, np.int64)
    for k in range(5, 0, -1):
        level[(u % (1 << k) != 0) | (v % (1 << k) != 0)] = k - 1
    depth = f_spacing / np.left_shift(2, level).astype(np.float64)
    depth[level == 5] = 0.0
    return depth.astype(np.float32)


def _nearest_valid(valid: np.ndarray) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """Per pixel (flat): the distance [px] to the nearest ``valid`` pixel, and a function from flat
    pixel indices to the flat index of their nearest valid pixel (only the pixels asked for are
    mapped: the few a keyframe's voxels fill, not the whole image)."""
    if valid.all() or not valid.any():
        return np.where(valid.reshape(-1), 0.0, np.inf).astype(np.float32), lambda pix: pix
    dist, label = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 5,
                                                  labelType=cv2.DIST_LABEL_PIXEL)
    label = label.reshape(-1)
    valid_pixels = np.flatnonzero(valid)
    return dist.reshape(-1), lambda pix: valid_pixels[label[pix] - 1]


_SPLIT = (-0.75, -0.25, 0.25, 0.75)
_FOOTPRINT_SAMPLES = np.array([(a, b) for a in _SPLIT for b in _SPLIT], np.float32)
"""Where a voxel's footprint is sampled, in half footprints: the centres of a 4 x 4 split of it."""
_PREFILTER_PX = 8  # half-width of the deepest-depth filter that rules out hidden voxels' footprints


def _unhide(pix: np.ndarray, z: np.ndarray, reach: np.ndarray, u: np.ndarray, v: np.ndarray,
            z_img: np.ndarray, trunc: np.float32, band: np.float32) -> None:
    """Voxels whose centre ray meets a surface in front of their truncation band (hidden at the
    centre) but whose footprint (``reach`` px half-width) shows a surface within ``band`` of their
    depth read that pixel instead (the one whose depth is nearest the voxel's; the first sample of
    :data:`_FOOTPRINT_SAMPLES` on a tie): ``pix`` is changed in place. ``u``, ``v``: the voxels'
    centre pixels (integers)."""
    flat = z_img.reshape(-1)
    d = flat[pix]
    hidden = (d > 0) & (d - z < -trunc) & (reach >= 1.0)
    if not hidden.any():
        return
    h, w = z_img.shape
    # a footprint that fits in the square of _PREFILTER_PX around the centre pixel and whose
    # deepest depth there is nearer than z - band holds no sample within band: skip it
    r = _PREFILTER_PX
    deepest = cv2.dilate(z_img, np.ones((2 * r + 1, 2 * r + 1), np.uint8)).reshape(-1)
    fits = _FOOTPRINT_SAMPLES.max() * reach <= r  # rint(u + a * reach) stays within u +- r
    hidden &= ~fits | (deepest[v * w + u] >= z - band)
    k = np.flatnonzero(hidden)
    if not len(k):
        return
    rk = reach[k, None]
    uu = np.rint(u[k, None] + _FOOTPRINT_SAMPLES[None, :, 0] * rk).astype(np.int64)
    vv = np.rint(v[k, None] + _FOOTPRINT_SAMPLES[None, :, 1] * rk).astype(np.int64)
    np.clip(uu, 0, w - 1, out=uu)
    np.clip(vv, 0, h - 1, out=vv)
    p = vv * w + uu  # (K, 16) sample pixels
    dd = flat[p]
    err = np.abs(dd - z[k, None])
    err[dd <= 0] = np.inf
    j = np.argmin(err, axis=1)
    rows = np.arange(len(k))
    ok = err[rows, j] <= band
    pix[k[ok]] = p[rows[ok], j[ok]]


class SemanticTsdf:
    """A robot-centred semantic TSDF on an open3d ``VoxelBlockGrid`` (CPU)."""

    def __init__(self, config: TsdfConfig | None = None) -> None:
        self.config = c = config or TsdfConfig()
        self.device = o3c.Device("CPU:0")
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "votes", "views"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32, o3c.uint8),
            attr_channels=((1), (1), (c.num_classes), (1)),
            voxel_size=c.voxel_size,
            block_resolution=c.block_resolution,
            block_count=c.initial_blocks,
            device=self.device,
        )
        r = c.block_resolution
        lz, ly, lx = np.meshgrid(np.arange(r), np.arange(r), np.arange(r), indexing="ij")
        # voxel offsets inside a block in the grid's memory order (z, y, x): (r^3, 3) as (x, y, z)
        self._local = np.stack([lx.ravel(), ly.ravel(), lz.ravel()], axis=1).astype(np.int32)
        self._active: tuple[np.ndarray, np.ndarray] | None = None  # cache of active_blocks()

    # ------------------------------------------------------------------ state
    def __len__(self) -> int:
        """Number of active blocks."""
        return int(self.grid.hashmap().size())

    def active_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """(block coordinates (N,3) int32, buffer indices (N,) int64) of the active blocks (read-only,
        cached until blocks are activated or erased)."""
        if self._active is None:
            hm = self.grid.hashmap()
            buf = hm.active_buf_indices().to(o3c.int64)
            keys = hm.key_tensor()[buf].numpy().reshape(-1, 3).astype(np.int32)
            buf = buf.numpy().astype(np.int64)
            keys.flags.writeable = buf.flags.writeable = False
            self._active = keys, buf
        return self._active

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views of (tsdf (B,r,r,r), weight (B,r,r,r), votes (B,r,r,r,C)) indexed by buffer, z, y, x."""
        g = self.grid
        return (g.attribute("tsdf").numpy()[..., 0], g.attribute("weight").numpy()[..., 0],
                g.attribute("votes").numpy())

    def views(self) -> np.ndarray:
        """View of the per-voxel keyframe count (B,r,r,r) uint8 (see :meth:`_count_views`)."""
        return self.grid.attribute("views").numpy()[..., 0]

    def find(self, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Buffer indices (N,) and found mask (N,) of block coordinates (N,3)."""
        if not len(blocks):
            return np.zeros(0, np.int64), np.zeros(0, bool)
        buf, found = self.grid.hashmap().find(o3c.Tensor(np.ascontiguousarray(blocks, dtype=np.int32)))
        return buf.numpy().astype(np.int64), found.numpy().astype(bool)

    def voxel_values(self, voxels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tsdf, weight, votes (N,C), found) at global voxel indices (N,3); 0 where not allocated."""
        r = self.config.block_resolution
        voxels = np.asarray(voxels, dtype=np.int64).reshape(-1, 3)
        blocks = np.floor_divide(voxels, r)
        local = voxels - blocks * r
        _, first, inv = np.unique(pack_block_keys(blocks), return_index=True, return_inverse=True)
        buf_u, found_u = self.find(blocks[first].astype(np.int32))
        inv = inv.reshape(-1)
        buf, found = buf_u[inv], found_u[inv]
        tsdf, weight, votes = self.arrays()
        n = len(voxels)
        t = np.zeros(n, np.float32)
        w = np.zeros(n, np.float32)
        v = np.zeros((n, self.config.num_classes), np.float32)
        b, lx, ly, lz = buf[found], local[found, 0], local[found, 1], local[found, 2]
        t[found], w[found], v[found] = tsdf[b, lz, ly, lx], weight[b, lz, ly, lx], votes[b, lz, ly, lx]
        return t, w, v, found

    # ------------------------------------------------------------------ integration
    def integrate(self, depth: np.ndarray, labels: np.ndarray, K: np.ndarray,  # noqa: N803
                  T_odom_cam: np.ndarray) -> IntegrationStats:  # noqa: N803
        """Fuse one keyframe: z-depth [m] (H,W) NaN = unknown, class ids (H,W), 3x3 ``K``, 4x4 pose."""
        c = self.config
        depth = np.asarray(depth)
        labels = np.asarray(labels)
        if depth.ndim != 2 or labels.shape != depth.shape:
            raise ValueError(f"SemanticTsdf.integrate: depth must be (H, W) and semantics the same size, "
                             f"got {depth.shape} and {labels.shape}")
        T = np.asarray(T_odom_cam, dtype=np.float64)  # noqa: N806
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"SemanticTsdf.integrate: pose must be a finite 4x4 matrix, got {T.shape}")
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)  # noqa: N806
        if labels.size and int(labels.max()) >= c.num_classes:
            raise ValueError(f"SemanticTsdf.integrate: class id {int(labels.max())} >= num_classes "
                             f"{c.num_classes}")
        w_pix, vote_pix = observation_weights(depth, labels, c)
        z_img = np.where(w_pix > 0, depth, 0.0).astype(np.float32)
        pixels = int(np.count_nonzero(w_pix))
        if pixels == 0:
            return IntegrationStats(np.zeros((0, 3), np.int32), 0, 0)
        extrinsic = np.linalg.inv(T)
        new_blocks = self.grid.compute_unique_block_coordinates(
            o3d.t.geometry.Image(o3c.Tensor(z_img)), o3c.Tensor(K), o3c.Tensor(extrinsic),
            depth_scale=1.0, depth_max=float(c.max_depth), trunc_voxel_multiplier=float(c.truncation_voxels))
        self._activate(new_blocks)
        blocks, buf = self.active_blocks()
        blocks, buf = self._in_view(blocks, buf, K, extrinsic, depth.shape)
        if not len(buf):
            return IntegrationStats(np.zeros((0, 3), np.int32), 0, pixels)
        source = _nearest_valid(w_pix > 0) if c.footprint_fill > 0 else None
        updated = self._update_voxels(blocks, buf, z_img, w_pix, vote_pix, labels, K, extrinsic, source)
        changed = blocks[updated]
        if c.surface_views > 0:
            viewed = self._count_views(z_img, K, T)
            changed = np.unique(np.concatenate([changed, viewed]), axis=0)
        return IntegrationStats(changed, int(updated.sum()), pixels)

    def _count_views(self, z_img: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:  # noqa: N803
        """Count this keyframe once in every allocated voxel that one of its depth pixels (``z_img`` > 0)
        falls in (the nearest voxel centre of its 3D point), as :class:`~osiris_ros.eval.mapping.
        VisiblePlants` counts a voxel seen: by its footprint, not its centre ray. Pixels are taken on a
        grid at most a quarter voxel apart on the surface (:func:`_view_pixels`); returns the blocks (N,3)
        counted in."""
        c = self.config
        v, u = _view_pixels(z_img, K[0, 0] * c.voxel_size)
        z = z_img[v, u].astype(np.float64)
        cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
        vox = np.rint((cam @ T[:3, :3].T + T[:3, 3]) / c.voxel_size).astype(np.int64)
        r = c.block_resolution
        blocks = np.floor_divide(vox, r)
        keys, inv = np.unique(pack_block_keys(blocks), return_inverse=True)
        buf_u, found_u = self.find(unpack_block_keys(keys).astype(np.int32))
        buf, found = buf_u[inv.reshape(-1)], found_u[inv.reshape(-1)]
        local = vox[found] - blocks[found] * r
        mem = buf[found] * r**3 + (local[:, 2] * r + local[:, 1]) * r + local[:, 0]  # (buffer, z, y, x)
        views = self.views().reshape(-1)
        # a voxel several pixels fall in is written several times with the same value: counted once
        views[mem] = np.minimum(views[mem], 254) + 1
        return unpack_block_keys(keys[found_u]).astype(np.int32)

    def _activate(self, blocks: o3c.Tensor) -> None:
        """Allocate ``blocks``; new ones start empty (a buffer freed by ``erase_blocks`` keeps old data)."""
        buf, fresh = self.grid.hashmap().activate(blocks)
        self._active = None  # activation may also rehash (move buffers)
        fresh_buf = buf.numpy().astype(np.int64)[fresh.numpy().astype(bool)]
        if len(fresh_buf):
            tsdf, weight, votes = self.arrays()
            tsdf[fresh_buf] = 1.0
            weight[fresh_buf] = 0.0
            votes[fresh_buf] = 0.0
            self.views()[fresh_buf] = 0

    def _in_view(self, blocks: np.ndarray, buf: np.ndarray, K: np.ndarray, extrinsic: np.ndarray,  # noqa: N803
                 shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Blocks whose bounding sphere meets the view frustum up to max_depth + truncation."""
        c = self.config
        half = 0.5 * c.block_size
        centres = (blocks.astype(np.float64) * c.block_size + half - 0.5 * c.voxel_size)
        pc = centres @ extrinsic[:3, :3].T + extrinsic[:3, 3]
        radius = half * np.sqrt(3.0) + c.truncation
        z = pc[:, 2]
        zc = np.maximum(z, 1e-3)
        u = K[0, 0] * pc[:, 0] / zc + K[0, 2]
        v = K[1, 1] * pc[:, 1] / zc + K[1, 2]
        margin_u = K[0, 0] * radius / zc
        margin_v = K[1, 1] * radius / zc
        h, w = shape
        keep = ((z > -radius) & (z < c.max_depth + radius) & (u > -margin_u) & (u < w + margin_u)
                & (v > -margin_v) & (v < h + margin_v))
        keep |= np.linalg.norm(pc, axis=1) < radius  # the block around the camera
        return blocks[keep], buf[keep]

    def _update_voxels(self, blocks: np.ndarray, buf: np.ndarray, z_img: np.ndarray, w_pix: np.ndarray,
                       vote_pix: np.ndarray, labels: np.ndarray, K: np.ndarray,  # noqa: N803
                       extrinsic: np.ndarray, source: tuple[np.ndarray, Callable] | None) -> np.ndarray:
        """The projective update of every voxel of ``buf``; returns which blocks changed. ``source``:
        (distance [px] to the nearest pixel with depth per pixel, pixel -> that pixel), see
        :func:`_nearest_valid`."""
        c = self.config
        r3 = c.block_resolution**3
        h, w = z_img.shape
        # voxel world positions (block-major, z, y, x order inside a block, as the grid stores them)
        # (int32: exact for any block key, half the memory traffic of int64)
        r = np.int32(c.block_resolution)
        vox = (blocks.astype(np.int32)[:, None, :] * r + self._local[None]).reshape(-1, 3)
        p = vox.astype(np.float32) * np.float32(c.voxel_size)
        R = extrinsic[:3, :3].astype(np.float32)  # noqa: N806
        pc = p @ R.T + extrinsic[:3, 3].astype(np.float32)
        z = pc[:, 2]
        in_front = z > 1e-3
        zs = np.where(in_front, z, 1.0)
        u = np.rint(K[0, 0] * pc[:, 0] / zs + K[0, 2]).astype(np.int64)
        v = np.rint(K[1, 1] * pc[:, 1] / zs + K[1, 2]).astype(np.int64)
        ok = in_front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx = np.flatnonzero(ok)
        pix = v[idx] * w + u[idx]
        trunc = np.float32(c.truncation)
        if source is not None:  # a voxel without depth at its centre pixel reads its footprint's nearest
            dist, nearest = source
            reach = np.float32(0.5 * c.footprint_fill * K[0, 0] * c.voxel_size) / z[idx]
            gap = dist[pix]
            fill = (gap > 0) & (gap <= reach)  # (a pixel with depth is its own nearest)
            pix[fill] = nearest(pix[fill])
            _unhide(pix, z[idx], reach, u[idx], v[idx], z_img, trunc, np.float32(c.voxel_size))
        d = z_img.reshape(-1)[pix]
        sdf = d - z[idx]
        use = (d > 0) & (sdf >= -trunc)
        idx, pix, sdf = idx[use], pix[use], sdf[use]
        obs_w = w_pix.reshape(-1)[pix]
        tsdf_obs = np.minimum(np.float32(1.0), sdf / trunc)
        tsdf, weight, votes = self.arrays()
        flat_t = tsdf.reshape(-1)
        flat_w = weight.reshape(-1)
        flat_v = votes.reshape(-1, c.num_classes)
        # memory index of each voxel: buffer * r^3 + position inside the block
        mem = (buf[:, None] * r3 + np.arange(r3)[None]).reshape(-1)[idx]
        w_old = flat_w[mem]
        w_new = w_old + obs_w
        flat_t[mem] = (flat_t[mem] * w_old + tsdf_obs * obs_w) / np.maximum(w_new, 1e-12)
        flat_w[mem] = np.minimum(w_new, np.float32(c.max_weight))
        tent = np.maximum(np.float32(0.0), 1.0 - np.abs(sdf) / trunc)
        vote = vote_pix.reshape(-1)[pix] * tent
        near = vote > 0
        if near.any():
            lab = np.asarray(labels).reshape(-1)[pix[near]].astype(np.int64)
            flat_v[mem[near], lab] += vote[near]  # each voxel once: no repeated index to accumulate
        # a vote total that keeps growing would freeze the label: scale votes down with the weight cap
        capped = mem[w_new > c.max_weight]
        if len(capped):
            total = flat_v[capped].sum(axis=1, keepdims=True)
            scale = np.minimum(1.0, 2.0 * c.max_weight / np.maximum(total, 1e-12))
            flat_v[capped] *= scale
        changed = np.zeros(len(buf), bool)
        changed[idx // r3] = True
        return changed

    # ------------------------------------------------------------------ meshing and window
    def blocks_beyond(self, position: np.ndarray, radius: float | None = None) -> np.ndarray:
        """Active block coordinates (N,3) whose centre lies farther than ``radius`` (xy) from ``position``."""
        blocks, _ = self.active_blocks()
        c = self.config
        r = c.active_radius if radius is None else radius
        centres = blocks[:, :2].astype(np.float64) * c.block_size + 0.5 * c.block_size
        far = np.linalg.norm(centres - np.asarray(position, dtype=np.float64)[:2], axis=1) > r
        return blocks[far]

    def erase_blocks(self, blocks: np.ndarray) -> None:
        """Drop blocks from the grid (after their mesh was archived)."""
        if len(blocks):
            self.grid.hashmap().erase(o3c.Tensor(np.ascontiguousarray(blocks, dtype=np.int32)))
            self._active = None

    def dense_region(self, lo_block: np.ndarray, hi_block: np.ndarray) -> tuple[np.ndarray, ...]:
        """Dense copies of the active blocks with coordinates in [lo_block, hi_block] (inclusive).

        Returns (origin voxel index (3,) int64, tsdf (float32, 1 where unallocated), weight (0 where
        unallocated)), arrays (nx, ny, nz) in x, y, z order."""
        tsdf, weight, _ = self.arrays()
        origin, (out_t, out_w) = self._densify(lo_block, hi_block, lambda buf: (tsdf[buf], weight[buf]),
                                               (np.float32(1.0), np.float32(0.0)))
        return origin, out_t, out_w

    def dense_surface(self, lo_block: np.ndarray, hi_block: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`dense_region`'s (origin, tsdf) and, instead of the weight, where a voxel may be surface
        (bool): its weight reaches ``min_weight``, or it is observed within one voxel of one that
        ``surface_views`` keyframes' depth points fell in: what marching cubes needs."""
        c = self.config
        tsdf, weight, _ = self.arrays()
        if not c.surface_views:  # (unallocated: tsdf 1, weight 0)
            origin, (out_t, valid) = self._densify(lo_block, hi_block,
                                                   lambda buf: (tsdf[buf], weight[buf] >= c.min_weight),
                                                   (np.float32(1.0), bool(0.0 >= c.min_weight)))
            return origin, out_t, valid
        views = self.views()

        def masks(buf: np.ndarray) -> tuple[np.ndarray, ...]:
            w = weight[buf]
            return tsdf[buf], w >= c.min_weight, w > 0, views[buf] >= c.surface_views

        origin, (out_t, enough, seen, viewed) = self._densify(
            lo_block, hi_block, masks, (np.float32(1.0), bool(0.0 >= c.min_weight), False, False))
        # the eight corners of a cube the surface crosses lie within one voxel of it
        if viewed.any():
            enough |= seen & grow_by_one_voxel(viewed)
        return origin, out_t, enough

    def _densify(self, lo_block: np.ndarray, hi_block: np.ndarray, values: Callable,
                 fills: tuple) -> tuple[np.ndarray, list[np.ndarray]]:
        """(origin voxel index, dense (nx, ny, nz) arrays) of per-voxel ``values(buffer indices)`` (arrays
        (B, r, r, r) in the grid's block layout) over the active blocks in [lo_block, hi_block], ``fills``
        elsewhere (their dtypes are the arrays')."""
        r = self.config.block_resolution
        lo = np.asarray(lo_block, np.int64)
        nb = tuple(int(v) for v in np.asarray(hi_block, np.int64) - lo + 1)
        dense = [np.full(nb + (r, r, r), f) for f in fills]  # (bx, by, bz, z, y, x): the grid's layout
        blocks, buf = self.active_blocks()
        inside = np.all((blocks >= lo) & (blocks <= np.asarray(hi_block)), axis=1)
        if inside.any():
            b = tuple((blocks[inside].astype(np.int64) - lo).T)
            for d, v in zip(dense, values(buf[inside]), strict=True):
                d[b] = v
        n = (nb[0] * r, nb[1] * r, nb[2] * r)
        # (bx, by, bz, z, y, x) -> (bx, x, by, y, bz, z) -> (nx, ny, nz)
        return lo * r, [d.transpose(0, 5, 1, 4, 2, 3).reshape(n) for d in dense]

    def labels_at(self, voxels: np.ndarray) -> np.ndarray:
        """Majority class (uint8, 0 without votes) of global voxel indices (N,3)."""
        _, _, votes, _ = self.voxel_values(voxels)
        return majority(votes)

    def region_votes(self, origin: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """The class votes (N,C) of the voxels ``origin + cells`` (``origin``: the block-aligned voxel index
        of a :meth:`dense_region`, ``cells`` (N,3) its array indices), 0 where not allocated:
        :meth:`voxel_values`' votes by a dense table of the blocks the cells span instead of a sort and
        hash lookups (the cells of one region share few blocks)."""
        r = self.config.block_resolution
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
        out = np.zeros((len(cells), self.config.num_classes), np.float32)
        if not len(cells):
            return out
        cell_block = cells // r
        first = cell_block.min(axis=0)
        table = np.full(tuple(cell_block.max(axis=0) - first + 1), -1, np.int64)
        blocks, buf = self.active_blocks()
        b = blocks.astype(np.int64) - (np.asarray(origin, np.int64) // r + first)
        inside = np.all((b >= 0) & (b < table.shape), axis=1)
        table[tuple(b[inside].T)] = buf[inside]
        where = table[tuple((cell_block - first).T)]
        local = cells - cell_block * r
        found = where >= 0
        # one flat row index into the (B r^3, C) votes (buffer, z, y, x order), not four fancy indices
        row = ((where[found] * r + local[found, 2]) * r + local[found, 1]) * r + local[found, 0]
        out[found] = np.take(self.arrays()[2].reshape(-1, self.config.num_classes), row, axis=0)
        return out

    def _window_blocks(self, position: np.ndarray, radius: float) -> np.ndarray:
        """Active block coordinates (N,3) whose centre lies within ``radius`` (xy) of ``position``."""
        c = self.config
        blocks, _ = self.active_blocks()
        if len(blocks):
            centres = blocks[:, :2].astype(np.float64) * c.block_size + 0.5 * c.block_size
            xy = np.asarray(position, dtype=np.float64)[:2]
            blocks = blocks[np.linalg.norm(centres - xy, axis=1) <= radius]
        return blocks

    def window_masks(self, position: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
        """The voxels of :meth:`dense_region` over the active blocks within ``radius`` (xy) of ``position``,
        as (origin voxel index, observed (weight > 0), occupied: observed with ``min_weight`` and within
        half a voxel of the surface, bool (nx, ny, nz); the occupied voxels' majority class, 0
        elsewhere, uint8), computed on the blocks before they are laid out densely (a quarter of the
        memory traffic of floats; the class only where occupied)."""
        c = self.config
        blocks = self._window_blocks(position, radius)
        if not len(blocks):
            z = np.zeros((0, 0, 0), bool)
            return np.zeros(3, np.int64), z, z, z.astype(np.uint8)
        tsdf, weight, votes = self.arrays()
        rows = votes.reshape(-1, c.num_classes)

        def masks(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            t, w = tsdf[buf], weight[buf]
            observed = w > 0
            occupied = observed & (w >= c.min_weight) & (np.abs(t) * c.truncation < 0.5 * c.voxel_size)
            labels = np.zeros(occupied.shape, np.uint8)
            k = np.flatnonzero(occupied)  # (block, z, y, x) order: row = buffer * r^3 + offset in the block
            r3 = c.block_resolution**3
            labels.reshape(-1)[k] = majority(np.take(rows, buf[k // r3] * r3 + k % r3, axis=0))
            return observed, occupied, labels

        origin, (observed, occupied, labels) = self._densify(blocks.min(axis=0), blocks.max(axis=0), masks,
                                                             (False, False, np.uint8(0)))
        return origin, observed, occupied, labels
