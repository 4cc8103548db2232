"""Line hypotheses for CORAL (paper III-E): minimal samples of two nearby plants.

In row crops the nearest neighbours of a plant are, overwhelmingly, its neighbours in the same
planting line, so a line through a plant and one of its few nearest neighbours is a good hypothesis;
hypotheses through two lines are rejected by the data and label-cost terms of the relaxation.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .geometry import canonical, direction, line_through, local_distances, local_inliers


def sample_nearby_pairs(points: np.ndarray, anchors: np.ndarray, rng: np.random.Generator,
                        neighbours: int = 4, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One hypothesis per anchor index: the line through the anchor and a random one of its
    ``neighbours`` nearest plants.  The partner is drawn for every plant (a fixed number of draws),
    so an anchor's hypothesis does not depend on which other plants are anchors (common random
    numbers: one plant more or less among the anchors changes one hypothesis, not all).
    Returns ``(lines (K, 3), midpoints (K, 2))``."""
    anchors = np.asarray(anchors, dtype=np.int64)
    if len(points) < 2:
        return np.zeros((0, 3)), np.zeros((0, 2))
    k = min(neighbours, len(points) - 1)
    pick = rng.integers(1, k + 1, size=len(points))
    if anchors.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    tree = tree if tree is not None else cKDTree(points)
    _, nn = tree.query(points[anchors], k=k + 1)
    nn = np.asarray(nn).reshape(len(anchors), k + 1)
    partner = nn[np.arange(len(anchors)), pick[anchors]]
    lines = line_through(points[anchors], points[partner])
    ok = np.any(lines[:, :2] != 0, axis=1)
    mid = 0.5 * (points[anchors] + points[partner])
    return canonical(lines[ok]), mid[ok]


def parallel_through(points: np.ndarray, anchors: np.ndarray, lines: np.ndarray, extents: np.ndarray,
                     margin: float, reach: float, room: float) -> tuple[np.ndarray, np.ndarray]:
    """One hypothesis per anchor: the line through it parallel to the nearest of ``lines`` (along its
    support ``extents`` + ``margin``), for the anchors at least ``room`` and at most ``reach``
    sideways from every line.  The planting lines of a block are parallel, so a line not found yet
    beside found ones takes their direction: a two-plant sample's direction is rough (two plants one
    spacing apart, each scattered by sigma, tilt it by ~sigma / spacing rad) and its consensus can
    drift to a neighbouring line, the found lines' direction is known from all their plants.  A
    plant nearer a found line than ``room`` (where no other line fits: 3/4 of the spacing between
    lines) is clutter between lines, and a long straight line through it would cross the
    neighbouring lines where they bend.  Returns ``(lines, midpoints)``."""
    anchors = np.asarray(anchors, dtype=np.int64)
    if not len(lines) or not anchors.size:
        return np.zeros((0, 3)), np.zeros((0, 2))
    p = points[anchors]
    d = local_distances(p, lines, extents, margin)
    near = np.argmin(d, axis=1)
    dn = d[np.arange(len(p)), near]
    ok = (dn <= reach) & (dn >= room)
    nrm = lines[near[ok], :2]
    return canonical(np.column_stack([nrm, np.einsum("ij,ij->i", nrm, p[ok])])), p[ok]


def sample_within_groups(points: np.ndarray, groups: list[np.ndarray], per_group: int,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Hypotheses re-sampled around current lines: ``per_group`` lines through random pairs of the
    plants of each group (wide baselines, so the direction is accurate).  Every plant draws a random
    key per pick (a fixed number of draws) and a group's pick is its plant of lowest key, so a group's
    pairs change only when the plant picked leaves it (not when another group changes).
    Returns ``(lines, midpoints)``."""
    keys = rng.random((len(points), 2 * per_group))
    sizes = np.array([len(g) for g in groups], dtype=np.int64)
    big = sizes >= 2
    if per_group < 1 or not big.any():
        return np.zeros((0, 3)), np.zeros((0, 2))
    flat = np.concatenate([np.asarray(g, dtype=np.int64) for g, b in zip(groups, big, strict=True) if b])
    gid = np.repeat(np.arange(int(big.sum())), sizes[big])
    first = np.r_[0, np.cumsum(sizes[big])[:-1]]
    # per pick: each group's plant of lowest key (sorted by group, then key)
    pick = np.stack([flat[np.lexsort((keys[flat, c], gid))[first]] for c in range(2 * per_group)], axis=1)
    a, b = pick[:, :per_group].ravel(), pick[:, per_group:].ravel()
    keep = a != b
    lines = line_through(points[a[keep]], points[b[keep]])
    mid = 0.5 * (points[a[keep]] + points[b[keep]])
    ok = np.any(lines[:, :2] != 0, axis=1)
    return canonical(lines[ok]), mid[ok]


def suppress_duplicates(points: np.ndarray, lines: np.ndarray, score: np.ndarray, band: float,
                        max_shared: float = 0.5, extents: np.ndarray | None = None,
                        margin: float = 0.0) -> np.ndarray:
    """Greedy non-maximum suppression of hypotheses by shared support (as in J-linkage).

    Hypotheses are visited by decreasing ``score``; one is dropped when more than ``max_shared`` of
    its inliers (plants within ``band``, and within ``margin`` of its support if ``extents`` are
    given) are inliers of an already kept hypothesis, or when it has no inliers.  Returns the
    indices kept (in score order)."""
    if len(lines) == 0:
        return np.zeros(0, dtype=np.int64)
    # the inliers as a sparse (N, H) matrix straight from the mask's nonzeros (~1 % of it): a dense
    # matrix's conversion scans every entry
    rows, cols = np.nonzero(local_inliers(points, lines, extents, margin, band))
    inl = sp.csc_matrix((np.ones(len(rows), dtype=np.float32), (rows, cols)), shape=(len(points), len(lines)))
    shared = (inl.T @ inl).tocsr()
    support = np.asarray(inl.sum(axis=0)).ravel()
    ptr, cols, vals = shared.indptr, shared.indices, shared.data  # rows by hand: getrow costs ~0.3 ms
    kept: list[int] = []
    dominated = np.zeros(len(lines))
    for h in np.argsort(-np.asarray(score), kind="stable"):
        if support[h] == 0 or dominated[h] > max_shared * support[h]:
            continue
        kept.append(int(h))
        c = cols[ptr[h]:ptr[h + 1]]
        dominated[c] = np.maximum(dominated[c], vals[ptr[h]:ptr[h + 1]])
    return np.asarray(kept, dtype=np.int64)


def refine_by_consensus(points: np.ndarray, lines: np.ndarray, anchors: np.ndarray, band: float,
                        window: float, iterations: int = 5, min_inliers: int = 3,
                        chunk: int = 256, coarse_band: float = 0.0, fixed: bool = False,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Local optimisation of sampled hypotheses (as in LO-RANSAC) with a growing window: refit each
    line by total least squares on the plants within ``band`` of it and within a radius of its
    ``anchor`` that starts at ``window`` and doubles every iteration, so a
    two-plant sample grows into the planting line it lies on instead of drifting across lines.

    The first refits use the wider ``coarse_band`` (when larger than ``band``), narrowing to ``band``
    from the third on: a two-plant sample's direction is rough. ``fixed``: the lines keep their
    direction and refit only their offset (the mean offset of their inliers).

    Returns ``(lines, centroids of their inliers, inlier counts, extents)`` (extents: (L, 2) span of
    the last inliers along each line's direction); hypotheses that keep fewer than ``min_inliers``
    inliers are dropped."""
    if len(lines) == 0:
        return lines, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
    pts = np.asarray(points, float)
    centre = pts.mean(axis=0)
    q = (pts - centre).astype(np.float32)
    feats = np.column_stack([np.ones(len(q)), q, q[:, 0] ** 2, q[:, 0] * q[:, 1], q[:, 1] ** 2])
    feats = feats.astype(np.float32)
    cur = lines.copy()
    cur[:, 2] -= cur[:, :2] @ centre
    anc = (np.asarray(anchors, float) - centre).astype(np.float32)
    out_mid = np.zeros((len(cur), 2))
    out_cnt = np.zeros(len(cur))
    q2 = np.sum(q * q, axis=1)[:, None]
    out_ext = np.zeros((len(cur), 2))
    for a in range(0, len(cur), chunk):
        h = cur[a:a + chunk].astype(np.float32)
        an = anc[a:a + chunk]
        d2 = q2 - 2.0 * q @ an.T + np.sum(an * an, axis=1)[None, :]
        for it in range(iterations):
            b_it = max(band, coarse_band * max(0.0, 1.0 - 0.5 * it))
            r = q @ h[:, :2].T  # (N, L) offsets, in place
            r -= h[:, 2]
            m = np.abs(r, out=r) < b_it
            m &= d2 < (window * 2.0 ** it) ** 2
            s = feats.T @ m.astype(np.float32)  # (6, L): count, sums, second moments
            cnt = np.maximum(s[0], 1.0)
            mx, my = s[1] / cnt, s[2] / cnt
            cxx, cxy, cyy = s[3] / cnt - mx * mx, s[4] / cnt - mx * my, s[5] / cnt - my * my
            theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # major axis of the inliers
            nx, ny = (h[:, 0], h[:, 1]) if fixed else (-np.sin(theta), np.cos(theta))
            h = np.where((s[0] >= 2)[:, None], np.column_stack([nx, ny, nx * mx + ny * my]), h)
        out_mid[a:a + chunk] = np.column_stack([mx, my]) + centre
        out_cnt[a:a + chunk] = s[0]
        cur[a:a + chunk] = h
        # support of the last inliers along the (canonical) direction of each refined line
        dirs = direction(canonical(h.astype(float))).astype(np.float32)
        t = q @ dirs.T
        out_ext[a:a + chunk, 0] = np.where(m, t, np.inf).min(axis=0)
        out_ext[a:a + chunk, 1] = np.where(m, t, -np.inf).max(axis=0)
    cur[:, 2] += cur[:, :2] @ centre
    keep = out_cnt >= min_inliers
    lines_out = canonical(cur[keep])
    shift = (direction(lines_out) @ centre)[:, None]
    return lines_out, out_mid[keep], out_cnt[keep], out_ext[keep] + shift
