"""Euclidean signed distance field of the active window, in the height band a ground robot drives
through (paper III-A/III-B; Hydra and voxblox build the ESDF from the TSDF surface voxels).

Obstacles are the window's surface voxels (``OccupancyWindow.occupied``) that a ground robot can
hit: not ground, and between ``step_height`` and ``robot_height`` above the *local ground*.

* **Band.** ``step_height`` (0.15 m) is what the wheels roll over (a Husky A200 has 0.13 m of ground
  clearance): clods, fallen fruit, the TSDF's noisy ground. ``robot_height`` (1.0 m) is the top of the
  robot with its sensor mast (the demo's ZED sits at 0.7 m): canopy above it (a vine trellis at
  1.8 m) is passable, anything in between is an obstacle.
* **Ground.** A voxel whose class is a ground class (soil, path, grass: ``osiris_ros/semantics.py``)
  is never an obstacle. The local ground height is the median height of the ground-labelled surface
  voxels in ``ground_cell`` (1 m) cells, filled from the nearest cell where a cell saw none and
  interpolated bilinearly, so slopes and undulation are followed; a window without any ground label
  (no semantics) uses a low quantile of the lowest surface of each column instead.

The band is collapsed onto the ground plane: a column (x, y) is an obstacle if any of its voxels is,
so the field is the horizontal distance a ground robot's vertical-prism footprint keeps from
obstacles, exact and with each cell's nearest obstacle cell (the feature transform), from scipy's
exact Euclidean distance transform (Maurer et al. 2003). This makes the GVD a 2D one (a "2D-like
slab" of voxblox_skeleton, Oleynikova et al. 2018): lines of cells with two basis points, vertices
with three.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from osiris_ros.semantics import CLASS_BY_NAME, TRAVERSABLE_IDS
from osiris_ros.settings import setting

GROUND_CLASS_NAMES = ("soil", "path", "grass")


@dataclass(frozen=True)
class OccupancyWindow:
    """The TSDF's active window as voxels: what the ESDF is built from.

    ``origin`` (3,): world (odom) position of the centre of voxel (0, 0, 0) [m]; ``voxel_size`` [m];
    ``occupied`` bool (nx, ny, nz): voxels containing surface; ``observed`` bool (nx, ny, nz): voxels
    the TSDF has observed (free or occupied); ``labels`` uint8 (nx, ny, nz): majority class of the
    occupied voxels (0 elsewhere); ``robot_position`` (3,): current camera position in odom.
    """

    origin: np.ndarray
    voxel_size: float
    occupied: np.ndarray
    observed: np.ndarray
    labels: np.ndarray
    robot_position: np.ndarray

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 3 or occ.dtype != bool:
            raise ValueError(f"OccupancyWindow.occupied: expected a bool (nx, ny, nz) array, got "
                             f"{occ.dtype} {occ.shape}")
        for name in ("observed", "labels"):
            a = np.asarray(getattr(self, name))
            if a.shape != occ.shape:
                raise ValueError(f"OccupancyWindow.{name}: expected shape {occ.shape} like occupied, "
                                 f"got {a.shape}")
        if np.asarray(self.observed).dtype != bool:
            raise ValueError("OccupancyWindow.observed: expected a bool array")
        for name in ("origin", "robot_position"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"OccupancyWindow.{name}: expected 3 finite numbers, got {v!r}")
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise ValueError(f"OccupancyWindow.voxel_size: expected > 0 m, got {self.voxel_size!r}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(np.asarray(self.occupied).shape)


@dataclass(frozen=True)
class EsdfConfig:
    """Height band ``[step_height, robot_height]`` above the local ground [m] in which surface is an
    obstacle; ``ground_classes``: class ids that are terrain (never obstacles); ``ground_cell`` [m]:
    resolution of the local ground estimate; ``no_label_ground_quantile``: the quantile of the
    columns' lowest surfaces taken as ground where no voxel carries a ground class."""

    step_height: float = setting(0.15, "m above the local ground: lower surface is driven over", lo=0)
    robot_height: float = setting(1.0, "m above the local ground: higher surface passes over the robot",
                                  lo=0, lo_open=True)
    ground_classes: tuple[int, ...] = setting(tuple(CLASS_BY_NAME[n].id for n in GROUND_CLASS_NAMES),
                                              "class ids of terrain (never obstacles)", lo=0, hi=255)
    traversable_classes: tuple[int, ...] = setting(tuple(sorted(TRAVERSABLE_IDS)),
                                                   "ground class ids a robot may drive on", lo=0, hi=255)
    ground_cell: float = setting(1.0, "m; cell of the local ground estimate", lo=0, lo_open=True)
    no_label_ground_quantile: float = setting(0.1, "quantile of the lowest surfaces taken as ground "
                                              "where no voxel has a ground class", lo=0, hi=1)
    ground_gap: float = setting(0.6, "m; holes in the seen ground up to this wide are closed", lo=0)
    ground_label_radius: float = setting(0.5, "m; an unlabelled column takes the ground class of the "
                                         "nearest labelled one this near", lo=0)

    def __post_init__(self) -> None:
        if not 0 <= self.step_height < self.robot_height:
            raise ValueError(f"EsdfConfig: expected 0 <= step_height < robot_height, got "
                             f"{self.step_height}, {self.robot_height}")
        if self.ground_cell <= 0:
            raise ValueError(f"EsdfConfig.ground_cell: expected > 0 m, got {self.ground_cell}")


@dataclass(frozen=True)
class Esdf:
    """The band's distance field over the window's (x, y) cells.

    ``distance`` float32 (nx, ny) [m] to the nearest obstacle cell centre (inf: no obstacle in the
    window); ``nearest`` int32 (nx, ny, 2): that obstacle cell's (i, j) (-1: none); ``obstacle``,
    ``observed`` bool (nx, ny); ``traversable`` bool (nx, ny): False where the observed ground is
    labelled with a ground class that is not traversable (soil strips under the planting lines);
    ``ground_z`` float32 (nx, ny): local ground height [m]; ``origin`` (3,) and ``voxel_size`` as the
    window's; ``robot_position`` (3,); ``ground_seen`` bool (nx, ny): columns whose ground was seen.
    """

    origin: np.ndarray
    voxel_size: float
    distance: np.ndarray
    nearest: np.ndarray
    obstacle: np.ndarray
    observed: np.ndarray
    traversable: np.ndarray
    ground_z: np.ndarray
    robot_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ground_seen: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.ground_seen is None:
            object.__setattr__(self, "ground_seen", np.ones(self.distance.shape, dtype=bool))

    @property
    def shape(self) -> tuple[int, int]:
        return self.distance.shape

    def cell_xy(self, cells: np.ndarray) -> np.ndarray:
        """World (x, y) of the centres of (N, 2) integer cells."""
        return self.origin[:2] + np.asarray(cells, dtype=np.float64) * self.voxel_size

    def cell_position(self, cells: np.ndarray) -> np.ndarray:
        """World (x, y, ground z) of (N, 2) integer cells: places sit on the ground (base_link)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        xy = self.cell_xy(cells)
        return np.column_stack([xy, self.ground_z[cells[:, 0], cells[:, 1]]])

    def cells_of(self, xy: np.ndarray) -> np.ndarray:
        """Nearest integer cells (N, 2) of world points (N, >=2); may lie outside the window."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, np.shape(xy)[-1])[:, :2]
        return np.rint((xy - self.origin[:2]) / self.voxel_size).astype(np.int64)

    def inside(self, cells: np.ndarray, margin: int = 0) -> np.ndarray:
        cells = np.asarray(cells).reshape(-1, 2)
        nx, ny = self.shape
        return ((cells[:, 0] >= margin) & (cells[:, 0] < nx - margin)
                & (cells[:, 1] >= margin) & (cells[:, 1] < ny - margin))

    def distance_at(self, xy: np.ndarray) -> np.ndarray:
        """Distance [m] at the nearest cell of each world point; NaN outside the window."""
        cells = self.cells_of(xy)
        out = np.full(len(cells), np.nan, dtype=np.float64)
        ok = self.inside(cells)
        out[ok] = self.distance[cells[ok, 0], cells[ok, 1]]
        return out


def distance_transform(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance [cells] of each True cell of a 2D bool ``mask`` to the nearest False
    one, the same float64 values as ``scipy.ndimage.distance_transform_edt(mask)``, 3x faster: OpenCV's
    exact transform (float32) gives each cell's integer squared distance, whose float64 square root is
    scipy's value."""
    mask = np.asarray(mask, dtype=bool)
    if mask.all() or mask.ndim != 2:  # no False cell: scipy's own (degenerate) answer
        return ndimage.distance_transform_edt(mask)
    d = cv2.distanceTransform(np.ascontiguousarray(mask).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d = d.astype(np.float64)
    return np.sqrt(np.rint(d * d))


def _class_lut(ids) -> np.ndarray:
    """bool lookup table over uint8 class ids (faster than np.isin on a voxel grid)."""
    lut = np.zeros(256, dtype=bool)
    lut[np.asarray(ids, dtype=np.int64)] = True
    return lut


def local_ground(window: OccupancyWindow, config: EsdfConfig,
                 ground_voxels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(ground height [m] of each column (nx, ny), class of the top ground voxel of each column or 0).

    Ground-labelled surface voxels give each column a height (its top one); a ``ground_cell`` grid
    takes their median per cell, empty cells copy the nearest non-empty one, and the result is
    interpolated bilinearly back onto the columns.
    """
    occ = np.asarray(window.occupied)
    labels = np.asarray(window.labels)
    nx, ny, nz = occ.shape
    vs = window.voxel_size
    if ground_voxels is None:
        ground_voxels = occ & np.take(_class_lut(config.ground_classes), labels)
    ground = ground_voxels
    has_ground = ground.any(axis=2)
    top_k = nz - 1 - np.argmax(ground[:, :, ::-1], axis=2)  # top ground voxel of each column
    column_class = np.where(has_ground, np.take_along_axis(labels, top_k[:, :, None], 2)[:, :, 0], 0)
    if has_ground.any():
        sample_mask, sample_k, q = has_ground, top_k, 0.5
    else:  # no semantics: the lowest surface of each column, a low quantile per cell
        has_surface = occ.any(axis=2)
        if not has_surface.any():
            return np.full((nx, ny), window.origin[2], dtype=np.float32), column_class.astype(np.uint8)
        sample_mask, sample_k, q = has_surface, np.argmax(occ, axis=2), config.no_label_ground_quantile
    per_cell = max(1, int(round(config.ground_cell / vs)))
    gx, gy = -(-nx // per_cell), -(-ny // per_cell)
    ii, jj = np.nonzero(sample_mask)
    cell = (ii // per_cell) * gy + jj // per_cell
    z = sample_k[ii, jj].astype(np.float64)
    order = np.lexsort((z, cell))
    cell, z = cell[order], z[order]
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    counts = np.diff(np.r_[starts, len(cell)])
    coarse = np.full(gx * gy, np.nan)
    coarse[cell[starts]] = z[starts + np.floor(q * (counts - 1)).astype(np.int64)]
    coarse = coarse.reshape(gx, gy)
    empty = np.isnan(coarse)
    if empty.any():
        idx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        coarse = coarse[idx[0], idx[1]]
    # bilinear interpolation at the column centres (coarse cell centres at (c + 0.5) * per_cell - 0.5)
    ci = (np.arange(nx) + 0.5) / per_cell - 0.5
    cj = (np.arange(ny) + 0.5) / per_cell - 0.5
    gi, gj = np.meshgrid(ci, cj, indexing="ij")
    k = ndimage.map_coordinates(coarse, [gi, gj], order=1, mode="nearest")
    return (window.origin[2] + k * vs).astype(np.float32), column_class.astype(np.uint8)


def compute_esdf(window: OccupancyWindow, config: EsdfConfig | None = None) -> Esdf:
    """The band's obstacles, collapsed onto (x, y), and their exact distance + feature transform."""
    config = config or EsdfConfig()
    occ = np.asarray(window.occupied)
    labels = np.asarray(window.labels)
    nx, ny, nz = occ.shape
    vs = float(window.voxel_size)
    origin = np.asarray(window.origin, dtype=np.float64)
    is_ground = np.take(_class_lut(config.ground_classes), labels)  # 3x faster than lut[labels] on a grid
    ground_z, column_class = local_ground(window, config, occ & is_ground)
    # voxel index range of the band in each column (heights of voxel centres above the ground);
    # only the slab of z the band can reach in this window is looked at
    k_lo = np.ceil((ground_z + config.step_height - origin[2]) / vs).astype(np.int64)
    k_hi = np.floor((ground_z + config.robot_height - origin[2]) / vs).astype(np.int64)
    z0, z1 = max(0, int(k_lo.min())), min(nz, int(k_hi.max()) + 1)
    if z1 > z0:
        kk = np.arange(z0, z1)
        in_band = (kk >= k_lo[:, :, None]) & (kk <= k_hi[:, :, None])
        obstacle = (occ[:, :, z0:z1] & ~is_ground[:, :, z0:z1] & in_band).any(axis=2)
    else:
        obstacle = np.zeros((nx, ny), dtype=bool)
    observed = np.asarray(window.observed).any(axis=2)
    observed |= occ.any(axis=2)
    observed_3d = np.asarray(window.observed)
    ground_seen = _ground_seen(occ, observed_3d, ground_z, column_class, origin[2], vs, config)
    blocked = _class_lut(config.ground_classes) & ~_class_lut(config.traversable_classes)
    traversable = ~blocked[_spread_class(column_class, config.ground_label_radius / vs)]
    if obstacle.any():
        dist, idx = ndimage.distance_transform_edt(~obstacle, return_indices=True)
        distance = (dist * vs).astype(np.float32)
        nearest = np.stack(idx, axis=-1).astype(np.int32)
    else:
        distance = np.full((nx, ny), np.inf, dtype=np.float32)
        nearest = np.full((nx, ny, 2), -1, dtype=np.int32)
    return Esdf(origin, vs, distance, nearest, obstacle, observed, traversable, ground_z,
                np.asarray(window.robot_position, dtype=np.float64), ground_seen)


def _spread_class(column_class: np.ndarray, radius: float) -> np.ndarray:
    """Each unlabelled column takes the ground class of the nearest labelled column within
    ``radius`` cells (a TSDF's ground surface is sparse where few, far observations fall)."""
    labelled = column_class > 0
    if radius <= 0 or not labelled.any() or labelled.all():
        return column_class
    dist, idx = ndimage.distance_transform_edt(~labelled, return_indices=True)
    spread = column_class[idx[0], idx[1]]
    return np.where(labelled | (dist > radius), column_class, spread)


def _ground_seen(occ: np.ndarray, observed: np.ndarray, ground_z: np.ndarray, column_class: np.ndarray,
                 z0: float, vs: float, config: EsdfConfig) -> np.ndarray:
    """Columns whose ground level was observed -- a ground-labelled voxel, or any observed voxel
    within ``step_height`` of the local ground -- with holes up to ``ground_gap`` wide closed. A
    ground robot only drives where it has seen the ground's level, not where the map knows only the
    air higher up (around the top of a line's bushes)."""
    nz = occ.shape[2]
    k_g = (ground_z - z0) / vs
    s = max(config.step_height / vs, 1.0)
    k0, k1 = max(0, int(np.floor(k_g.min() - s))), min(nz, int(np.ceil(k_g.max() + s)) + 1)
    seen = column_class > 0
    if k1 > k0:
        kk = np.arange(k0, k1)
        near = np.abs(kk - k_g[:, :, None]) <= s
        seen |= ((occ[:, :, k0:k1] | observed[:, :, k0:k1]) & near).any(axis=2)
    r = config.ground_gap / (2 * vs)
    if r > 0 and seen.any() and not seen.all():
        grown = distance_transform(~seen) <= r
        seen = distance_transform(grown) > r  # closing: dilate, then erode by r
    return seen
