"""Generalised Voronoi Diagram of the band's free space, with basis points (paper III-B).

The GVD is the set of cells equidistant to at least two obstacles. As in Hydra's GVD integrator
(after Lau et al. 2013, "Efficient grid-based spatial representations for robot navigation in
dynamic environments", Alg. 4) it is found from the ESDF's feature transform: two 4-neighbours whose
nearest obstacles are *distinct* lie on either side of the bisector, and the one nearer to the
other's obstacle is a Voronoi cell. Distinct means far apart (L1 separation in cells, Hydra's
``voronoi_neighbor_l1_separation``) and seen from the cell under a wide angle (voxblox_skeleton's
``min_separation_angle``): the bushes of one planting line are one side of a lane, so the bisectors
of the gaps between them are not Voronoi cells, the lane's centre ridge is.

The number of basis points of a Voronoi cell is the number of distinct nearest obstacles among it
and its 8 neighbours (greedy clustering with the same test): 2 on a ridge, 3 at a junction (a
Voronoi vertex of the 2D slab). Cells closer than ``min_clearance`` to an obstacle, unobserved,
without seen ground, or on observed non-traversable ground (the soil strip under a line) are not part
of the GVD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from osiris_ros.mapping.esdf import Esdf
from osiris_ros.settings import setting

_RING = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], dtype=np.int64)
_LOWER_K, _LOWER_J = np.tril_indices(9, -1)  # the pairs (k, j < k) of a cell and its 8 neighbours


@dataclass(frozen=True)
class GvdConfig:
    """``min_clearance`` [m]: least distance to an obstacle of a GVD cell: half the robot's width (a
    Husky A200 is 0.67 m wide) plus ~0.25 m for path following on rough ground -- a lane the robot
    may drive, not a gap it would scrape through (a missing plant, between a line's last bush and its
    end post); ``parent_l1_separation`` [cells] and
    ``min_separation_angle_deg``: when two nearest obstacles count as distinct."""

    min_clearance: float = setting(0.6, "m; least distance of a GVD cell to an obstacle", lo=0)
    parent_l1_separation: int = setting(2, "cells; nearest obstacles closer (L1) are one basis point", lo=0)
    min_separation_angle_deg: float = setting(45.0, "deg; nearest obstacles seen under a smaller angle are "
                                              "one basis point", lo=0, hi=180)

    def __post_init__(self) -> None:
        if self.min_clearance < 0:
            raise ValueError(f"GvdConfig.min_clearance: expected >= 0 m, got {self.min_clearance}")
        if not 0 <= self.min_separation_angle_deg <= 180:
            raise ValueError(f"GvdConfig.min_separation_angle_deg: expected 0..180, got "
                             f"{self.min_separation_angle_deg}")


@dataclass(frozen=True)
class Gvd:
    """``mask`` bool (nx, ny): GVD cells; ``basis`` uint8 (nx, ny): their number of basis points (0
    off the GVD); ``candidates`` bool (nx, ny): cells the GVD may occupy (free, observed, traversable,
    clearance >= min_clearance); ``config`` the configuration it was extracted with."""

    mask: np.ndarray
    basis: np.ndarray
    candidates: np.ndarray
    config: GvdConfig = GvdConfig()

    @property
    def num_cells(self) -> int:
        return int(self.mask.sum())


def _distinct(cell: np.ndarray, pa: np.ndarray, pb: np.ndarray, config: GvdConfig) -> np.ndarray:
    """Whether obstacle cells ``pa`` and ``pb`` (..., 2) are distinct basis points of ``cell`` (..., 2)
    (arrays that broadcast against each other)."""
    far = np.abs(pa - pb).sum(axis=-1) > config.parent_l1_separation
    va, vb = (pa - cell).astype(np.float64), (pb - cell).astype(np.float64)
    na, nb = np.linalg.norm(va, axis=-1), np.linalg.norm(vb, axis=-1)
    cos = (va * vb).sum(axis=-1) / np.maximum(na * nb, 1e-12)
    return far & (cos <= math.cos(math.radians(config.min_separation_angle_deg)))


def candidate_cells(esdf: Esdf, config: GvdConfig) -> np.ndarray:
    return (
        esdf.observed
        & esdf.ground_seen
        & esdf.traversable
        & ~esdf.obstacle
        & np.isfinite(esdf.distance)
        & (esdf.distance >= config.min_clearance)
    )


def extract_gvd(esdf: Esdf, config: GvdConfig | None = None) -> Gvd:
    """Voronoi cells of the ESDF (neighbours' nearest-obstacle test) and their basis-point counts."""
    config = config or GvdConfig()
    nx, ny = esdf.shape
    cand = candidate_cells(esdf, config)
    voronoi = np.zeros((nx, ny), dtype=bool)
    basis = np.zeros((nx, ny), dtype=np.uint8)
    if not cand.any() or esdf.nearest[..., 0].max() < 0:
        return Gvd(voronoi, basis, cand, config)
    par = esdf.nearest.astype(np.int64)
    for off in ((1, 0), (0, 1)):
        a = cand[: nx - off[0], : ny - off[1]] & cand[off[0]:, off[1]:]
        ia, ja = np.nonzero(a)
        ib, jb = ia + off[0], ja + off[1]
        ca, cb = np.column_stack([ia, ja]), np.column_stack([ib, jb])
        pa, pb = par[ia, ja], par[ib, jb]
        d = _distinct(ca, pa, pb, config)
        ca, cb, pa, pb = ca[d], cb[d], pa[d], pb[d]
        d_a_pb = ((ca - pb) ** 2).sum(axis=1)
        d_b_pa = ((cb - pa) ** 2).sum(axis=1)
        sel = d_a_pb <= d_b_pa
        voronoi[ca[sel, 0], ca[sel, 1]] = True
        sel = d_b_pa <= d_a_pb
        voronoi[cb[sel, 0], cb[sel, 1]] = True
    cells = np.argwhere(voronoi)
    basis[cells[:, 0], cells[:, 1]] = count_basis(esdf, cells, config)
    mask = voronoi & (basis >= 2)
    basis[~mask] = 0
    return Gvd(mask, basis, cand, config)


def count_basis(esdf: Esdf, cells: np.ndarray, config: GvdConfig) -> np.ndarray:
    """Distinct nearest obstacles among each cell's own and its 8 neighbours' (greedy clustering)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    n = len(cells)
    if n == 0:
        return np.zeros(0, dtype=np.uint8)
    nx, ny = esdf.shape
    nb = np.concatenate([cells[:, None, :], cells[:, None, :] + _RING[None]], axis=1)  # (N, 9, 2)
    valid = (nb[..., 0] >= 0) & (nb[..., 0] < nx) & (nb[..., 1] >= 0) & (nb[..., 1] < ny)
    nbc = np.where(valid[..., None], nb, 0)
    par = esdf.nearest[nbc[..., 0], nbc[..., 1]].astype(np.int64)
    valid &= par[..., 0] >= 0
    # neighbour k is a new basis point unless it is not distinct from an earlier one that was; the
    # test is symmetric, so only the pairs (k, j < k) are computed: (N, 36), row k at k (k - 1) / 2
    distinct = _distinct(cells[:, None, :], par[:, _LOWER_K], par[:, _LOWER_J], config)
    rep = np.zeros((n, 9), dtype=bool)
    rep[:, 0] = valid[:, 0]
    for k in range(1, 9):
        earlier = distinct[:, k * (k - 1) // 2: k * (k + 1) // 2]
        rep[:, k] = valid[:, k] & ~(rep[:, :k] & ~earlier).any(axis=1)
    return rep.sum(axis=1).astype(np.uint8)
