"""The scale of a plant map, measured from the data (issue 11): how far plants scatter about their
planting lines, how far apart plants are along a line and how far apart neighbouring lines are.

The line tolerance (CORAL's outlier cost, the inlier band of every line, the chaining tolerances) is
``k * sigma``, with ``sigma`` the robust scatter of the plants about their lines, bounded below by
``tolerance_min`` and above by a fraction of the distance between neighbouring lines (so that two
lines of a row are never one band).  ``sigma`` comes from the median absolute residual of the plants
inside a band (1.4826 MAD for a Gaussian) corrected for the truncation of the band: for residuals
``r ~ N(0, s^2)`` kept when ``|r| < b``, ``median |r| = s * Phi^-1(1/4 + Phi(b / s) / 2)``, which
is solved for ``s`` by fixed-point iteration (Rousseeuw & Croux 1993 for the MAD; the truncated
form follows from the normal CDF).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtr, ndtri

from .geometry import distances, median
from .hypotheses import refine_by_consensus, sample_nearby_pairs, suppress_duplicates


@dataclass
class LineScale:
    """Scale of one plant map (metres)."""

    sigma: float
    """Robust scatter (standard deviation) of plants about their planting lines."""
    tolerance: float
    """Largest distance of a plant from its line's axis: the CORAL outlier cost and the inlier band."""
    spacing: float
    """In-row spacing: median distance between consecutive plants of a line (nearest-neighbour
    distance until lines are known)."""
    line_spacing: float
    """Median distance between neighbouring parallel lines (0 = not measured)."""
    residuals: int = 0
    """Number of residuals the estimate rests on."""
    curve_sigma: float = 0.0
    """Scatter of the plants about a local parabola along each line (0 = not measured, as ``sigma``)."""
    curve_tolerance: float = 0.0
    """The tolerance about a line's own smooth curve (``k`` x the plants' scatter about a local
    parabola along each line, within the same bounds; at most ``tolerance``): a straight piece of a
    bending line holds plants within ``tolerance`` of its axis, which takes in the bend; a plant is on
    a long line within ``curve_tolerance`` of its curve.  0 = ``tolerance``."""

    @property
    def plant_tolerance(self) -> float:
        """Largest distance of a plant from its line's curve (``curve_tolerance``, else ``tolerance``)."""
        return self.curve_tolerance if self.curve_tolerance > 0 else self.tolerance

    @property
    def plant_sigma(self) -> float:
        """Scatter of a plant about its line's curve (``curve_sigma``, else ``sigma``)."""
        return self.curve_sigma if self.curve_sigma > 0 else self.sigma


def curve_residuals(p: np.ndarray, line: np.ndarray, band: float, iterations: int = 2) -> np.ndarray:
    """Absolute residuals of plants ``p`` about the smooth curve of a line that may bend gently: the
    signed distances to ``line`` less a quadratic in the coordinate along it, fitted (least squares)
    to the plants within ``band`` of the last curve (of the line first).  A planting line is a smooth
    curve, over a window of a few tens of plants a parabola to second order, so its bend does not
    count as scatter.  Scaled by sqrt(n / (n - 3)) for the three coefficients fitted to n plants;
    the distances to ``line`` with fewer than 6 plants in the band."""
    r = p @ line[:2] - line[2]
    t = p @ np.array([line[1], -line[0]])
    t = t - (t.mean() if len(t) else 0.0)
    fit = np.zeros(len(r))
    for _ in range(iterations):
        on = np.abs(r - fit) < band
        if on.sum() < 6:
            return np.abs(r)
        coef = np.linalg.lstsq(np.column_stack([np.ones(int(on.sum())), t[on], t[on] ** 2]), r[on],
                               rcond=None)[0]
        fit = coef[0] + coef[1] * t + coef[2] * t * t
    n = int(np.sum(np.abs(r - fit) < band))
    return np.abs(r - fit) * np.sqrt(n / max(n - 3, 1))


def truncated_sigma(residuals: np.ndarray, band: float, iterations: int = 40) -> float:
    """Standard deviation of the Gaussian part of absolute ``residuals`` kept inside ``|r| < band``,
    the rest being clutter spread uniformly over the band: EM on the mixture
    ``w * N_trunc(0, s^2) + (1 - w) * U(0, band)``, started from the truncation-corrected median."""
    r = np.abs(np.asarray(residuals, float))
    r = r[r < band]
    if r.size < 3:
        return 0.0
    med = median(r)
    if med <= 1e-9:
        return 0.0
    s = min(1.4826 * med, band)
    if med < 0.45 * band:
        for _ in range(30):  # truncation-corrected median (no clutter)
            s_new = med / max(float(ndtri(0.25 + 0.5 * float(ndtr(band / s)))), 1e-6)
            done = abs(s_new - s) < 1e-6 * s
            s = min(s_new, band)
            if done:
                break
    w = 0.9
    half_norm, norm = np.sqrt(2.0 / np.pi), np.sqrt(2.0 * np.pi)
    for _ in range(iterations):
        c = band / s
        mass = max(2.0 * float(ndtr(c)) - 1.0, 1e-9)
        # responsibilities of the Gaussian part, in place (one buffer per step)
        g = r / s
        np.square(g, out=g)
        g *= -0.5
        np.exp(g, out=g)
        g *= w * half_norm / s
        g /= mass
        u = (1.0 - w) / band
        gam = np.divide(g, g + u)
        w = float(np.clip(gam.mean(), 0.05, 0.999))
        # variance of a normal truncated at +-c, as a fraction of s^2
        frac = max(1.0 - 2.0 * c * np.exp(-0.5 * c * c) / norm / mass, 1e-3)
        g = np.multiply(gam, r, out=g)
        g *= r
        s_new = float(np.sqrt(np.sum(g) / max(gam.sum(), 1e-9) / frac))
        s_new = min(max(s_new, 1e-4), band)
        if abs(s_new - s) < 1e-5 * s:
            s = s_new
            break
        s = s_new
    return float(s)


def bounded_tolerance(sigma: float, k: float, tolerance_min: float, line_spacing: float,
                      row_spacing_max: float) -> float:
    """``k * sigma`` within ``[tolerance_min, line_spacing / 4]`` (``row_spacing_max / 4`` if the line
    spacing is not measured)."""
    cap = 0.25 * (line_spacing if line_spacing > 0 else row_spacing_max)
    return float(np.clip(k * sigma, tolerance_min, max(cap, tolerance_min)))


def neighbour_line_spacing(points: np.ndarray, lines: np.ndarray, groups: list[np.ndarray],
                           min_offset: float, max_angle: float = np.radians(2.0)) -> float:
    """Median distance from each line to its nearest parallel line (weighted by the line's plants;
    farther than ``min_offset``; the distance from the mean of each line's plants ``groups[k]`` to
    the other line must agree both ways within 20 %, so lines crossing at a small angle are not
    neighbours); 0 if none."""
    if len(lines) < 2:
        return 0.0
    mids = np.array([points[g].mean(axis=0) if len(g) else np.zeros(2) for g in groups])
    off = distances(mids, lines)  # off[a, b]: centre of a to line b
    cos = np.abs(lines[:, :2] @ lines[:, :2].T)
    sym = np.abs(off - off.T) <= 0.2 * np.maximum(off, off.T)
    ok = (cos > np.cos(max_angle)) & (off > min_offset) & sym
    np.fill_diagonal(ok, False)
    near = np.where(ok, off, np.inf).min(axis=1)
    has = np.isfinite(near)
    if not has.any():
        return 0.0
    # weighted median (weight: the line's plants), so that short stray lines count little
    w = np.array([len(g) for g in groups], float)[has] + 1e-9
    srt = np.argsort(near[has])
    cw = np.cumsum(w[srt])
    return float(near[has][srt][np.searchsorted(cw, 0.5 * cw[-1])])


def along_dominant(lines: np.ndarray, weight: np.ndarray, tol: float) -> np.ndarray:
    """Mask of the ``lines`` whose direction is within ``tol`` (rad) of the dominant one: the direction
    with the largest ``weight`` of lines within ``tol`` of it (directions modulo pi)."""
    if len(lines) == 0:
        return np.zeros(0, dtype=bool)
    th = np.arctan2(lines[:, 1], lines[:, 0]) % np.pi
    diff = np.abs(th[:, None] - th[None, :])
    near = np.minimum(diff, np.pi - diff) <= tol
    best = int(np.argmax(near.astype(float) @ np.asarray(weight, float)))
    return near[best]


def estimate_scale(points: np.ndarray, rng: np.random.Generator, k: float = 3.0, tolerance_min: float = 0.05,
                   row_spacing_max: float = 4.0, min_plants: int = 4, samples: int = 64, max_lines: int = 60,
                   tree: cKDTree | None = None, dominant_deg: float = 5.0) -> LineScale:
    """Scale of a plant map before any line is known: local line hypotheses (two nearby plants,
    grown by consensus over a window of ~20 plant spacings), the best non-overlapping ones kept, those
    along the dominant direction (within ``dominant_deg`` of the direction most of the densest lines
    take: the planting lines of a block are parallel and their plants closer than the lines, a chance
    alignment across them is not), and the scatter of their inliers; twice, the second time
    with the band of the first estimate."""
    pts = np.asarray(points, float)
    n = len(pts)
    tree = tree if tree is not None else cKDTree(pts)
    spacing = max(float(np.median(tree.query(pts, k=2)[0][:, 1])), 1e-3) if n >= 2 else 1.0
    band = float(np.clip(0.5 * spacing, tolerance_min, 0.25 * row_spacing_max))
    anchors = rng.choice(n, size=min(samples, n), replace=False)
    h, mid = sample_nearby_pairs(pts, anchors, rng, 3, tree)
    sigma, sigma_c, line_spacing, used = 0.0, 0.0, 0.0, 0
    window = 3.0 * spacing
    for _ in range(2):
        lines, centre, cnt, ext = refine_by_consensus(pts, h, mid, band, window, 4, max(min_plants + 2, 6))
        if not len(lines):
            break
        keep = suppress_duplicates(pts, lines, cnt, band, 0.3)[:max_lines]
        # plants are closest along their planting lines: lines across the rows, or through clutter,
        # are sparse; keep the dense ones, along the direction most of them take
        density = cnt[keep] / np.maximum(ext[keep, 1] - ext[keep, 0], spacing)
        dense = density >= 0.5 * np.percentile(density, 90)
        keep, density = keep[dense], density[dense]
        keep = keep[along_dominant(lines[keep], density, np.radians(dominant_deg))]
        lines, centre = lines[keep], centre[keep]
        # residuals of each kept line's own inliers (inside its band and last consensus window)
        res, groups, res_c = [], [], []
        for ln, c in zip(lines, centre, strict=True):
            idx = np.asarray(tree.query_ball_point(c, 8.0 * window), dtype=np.int64)
            r = np.abs(pts[idx] @ ln[:2] - ln[2])
            groups.append(idx[r < band])
            res.append(r[r < band])
            rc = curve_residuals(pts[idx], ln, band)
            res_c.append(rc[rc < band])
        res = np.concatenate(res)
        used = len(res)
        sigma = truncated_sigma(res, band)
        sigma_c = truncated_sigma(np.concatenate(res_c), band)
        line_spacing = neighbour_line_spacing(pts, lines, groups, 4.0 * max(sigma, 0.02),
                                              np.radians(dominant_deg))
        band = bounded_tolerance(sigma, 1.6 * k, max(tolerance_min, 0.25 * spacing), line_spacing,
                                 row_spacing_max)
    if used < 10:  # too few plants on lines to measure: the nearest-neighbour prior
        sigma = sigma_c = band / k
    tol = bounded_tolerance(sigma, k, tolerance_min, line_spacing, row_spacing_max)
    tol_c = min(bounded_tolerance(sigma_c, k, tolerance_min, line_spacing, row_spacing_max), tol)
    return LineScale(sigma=float(sigma), tolerance=tol, spacing=spacing, line_spacing=line_spacing,
                     residuals=used, curve_sigma=float(sigma_c) if sigma_c > 0 else 0.0,
                     curve_tolerance=tol_c if sigma_c > 0 else 0.0)


def spacing_likelihood(t: np.ndarray, sigma: float, grid: np.ndarray, jitter: float = 0.1,
                       clutter: float = 0.1, max_steps: int = 48) -> np.ndarray:
    """Log-likelihood, for each in-row spacing ``s`` of ``grid``, of the steps between the consecutive
    plants of one planting line (coordinates ``t`` along it), allowing for missing plants: a step is
    ``k`` spacings (``k - 1`` plants missing; ``k`` geometric, with the share ``p`` of present plants
    by EM for each ``s``) plus noise of variance ``2 sigma^2 + k (jitter s)^2`` (two positions
    scattered by ``sigma``; a planting spacing that varies by ``jitter`` of itself from plant to
    plant), or with probability ``clutter`` a step cut by a stray plant (uniform up to the longest
    step).  Steps longer than 4 median steps are gaps (bridged or not), not spacings, and at most
    ``max_steps`` steps are used (evenly picked).  Zeros with fewer than two steps."""
    d = np.diff(np.sort(np.asarray(t, float)))
    grid = np.asarray(grid, float)
    if len(d) < 2:
        return np.zeros(len(grid))
    d = d[d <= 4.0 * median(d)]
    if len(d) > max_steps:
        d = d[np.linspace(0, len(d) - 1, max_steps).round().astype(int)]
    s = grid[:, None, None]  # (G, 1, 1)
    k = np.arange(1, int(np.ceil(d.max() / max(grid.min(), 1e-6))) + 2, dtype=float)[None, None, :]
    var = 2.0 * sigma ** 2 + k * (jitter * s) ** 2 + 1e-12
    logn = -0.5 * (d[None, :, None] - k * s) ** 2 / var - 0.5 * np.log(2.0 * np.pi * var)  # (G, M, K)
    log_u = np.log(clutter) - np.log(max(float(d.max()), 1e-6))
    p = np.full((len(grid), 1, 1), 0.8)
    for it in range(7):  # EM on p; the last pass gives the likelihood
        la = np.log1p(-clutter) + np.log(p) + (k - 1.0) * np.log1p(-np.minimum(p, 1.0 - 1e-9)) + logn
        top = np.maximum(la.max(axis=2, keepdims=True), log_u)
        w = np.exp(la - top)
        total = w.sum(axis=2, keepdims=True) + np.exp(log_u - top)
        if it == 6:
            return np.sum(top[..., 0] + np.log(total[..., 0]), axis=1)
        resp = w / total
        p = np.clip(resp.sum(axis=(1, 2), keepdims=True)
                    / np.maximum((resp * k).sum(axis=(1, 2), keepdims=True), 1e-9), 1e-3, 1.0)
    raise AssertionError("unreachable")


def spacing_grid(*medians: float, points: int = 64) -> np.ndarray:
    """Candidate in-row spacings for lines of median steps ``medians``: 0.4 x the least to 1.3 x the
    largest (a median step is at most a few spacings with missing plants, at least most of one with
    clutter), log-spaced."""
    lo, hi = 0.4 * min(medians), 1.3 * max(medians)
    return np.geomspace(max(lo, 1e-3), max(hi, 2e-3), points)


def rel_change(a: float, b: float) -> float:
    """The change from ``a`` to ``b`` relative to their mean."""
    return abs(a - b) / max(0.5 * (a + b), 1e-9)


def spacings_differ(t1: np.ndarray, t2: np.ndarray, sigma: float, change: float, sigmas: float = 3.0,
                    tests: int = 1) -> bool:
    """Whether two planting lines (plant coordinates ``t1``, ``t2`` along each) have in-row spacings
    that differ by more than ``change`` (relative to their mean) and significantly: the likelihood
    ratio of one spacing each against one common spacing (missing plants allowed,
    :func:`spacing_likelihood`; one degree of freedom) is beyond the two-sided ``sigmas`` level, shared
    out over the ``tests`` pairs of lines a farm compares (Bonferroni: the chance of any false split is
    that of one test at ``sigmas``).  On rough maps a short line's spacing is too uncertain to say.
    Lines whose median steps differ by less than ``change`` do not differ (as when the median steps
    were compared; the likelihoods are then not computed)."""
    m1, m2 = (median(np.diff(np.sort(t))) if len(t) > 2 else 0.0 for t in (t1, t2))
    if m1 <= 0 or m2 <= 0 or rel_change(m1, m2) <= change:
        return False
    grid = spacing_grid(m1, m2, points=96)
    l1, l2 = spacing_likelihood(t1, sigma, grid), spacing_likelihood(t2, sigma, grid)
    s1, s2 = grid[int(np.argmax(l1))], grid[int(np.argmax(l2))]
    if rel_change(s1, s2) <= change:
        return False
    return bool(2.0 * (l1.max() + l2.max() - np.max(l1 + l2)) > bound_sigmas(sigmas, tests) ** 2)


def bound_sigmas(sigmas: float, tests: int) -> float:
    """The two-sided level, in standard deviations, of one of ``tests`` tests that together keep the
    chance of any false alarm at that of one test at ``sigmas`` (Bonferroni)."""
    # scipy.stats.norm's own sf and isf (ndtr(-x), -ndtri(q)), called directly: the same numbers
    # without importing scipy.stats (~1 CPU-s, paid by the first keyframe of a live run) or its
    # ~0.4 ms of argument handling per call
    return float(-ndtri(ndtr(-sigmas) / max(tests, 1)))
