"""The common bow of a block's planting lines: rows planted side by side bend together.

A block's planting lines are laid out parallel to one another, so where one bends (a field that
follows the terrain, a vineyard on a curved boundary) its neighbours bend the same way: they are
offset curves of one another. Over a block a few hundred metres long that shared curve is, to second
order, a parabola ``c (t - t0)^2`` of the coordinate ``t`` along the block's direction. Straight
hypotheses fit such rows only in pieces (a chord of a row that bows 1 m over 40 m leaves it by half a
metre at one end and runs onto the next row), so the reasoning measures the bow on the lines of a
first fit and, where it is significant and common to the lines, fits again on the plants with the bow
taken out, then puts the lines it found back on the bow.

The bow is the inverse-variance weighted mean of the lines' own quadratic coefficients (least squares
of each long line's plants, an iteration dropping plants beyond 2.5 of its residual scatter), its
standard error widened by the lines' overdispersion about it (a random-effects mean, as DerSimonian
and Laird's, Controlled Clinical Trials 1986: a first fit's pieces scatter more than their own errors
say). It is used when it differs from 0 by more than
``BOW_SIGMAS`` of that error, when ``BOW_AGREE`` of the lines bend its way, and when it moves a plant
by more than half the line tolerance over the block (its sagitta). It holds over the stretch of the
block it was measured on; beyond, the curve goes on along its tangent (a parabola extrapolated grows
without bound), and once the plants reach ``REMEASURE`` of that stretch farther, it is measured again.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .geometry import tls_fit

BOW_SIGMAS = 3.0
"""Significance of the common bow against straight lines, in standard errors."""
BOW_AGREE = 0.8
"""Least share of the lines that bend the way of the common bow."""
BOW_REFITS = 2
"""Fits with the bow taken out, each measuring what the last one left (a first fit's pieces show
part of the bow: 80 % of it on the vineyard profile's hard case)."""
REMEASURE = 0.25
"""Share of the measured stretch the plants may reach beyond it before the bow is measured again."""
BENT_STEP = 2.0
"""Vertex spacing (m) of a planting line's polyline put back on the bow (a bow of 1 m over 40 m
departs from its chords by under 3 mm at that spacing)."""


@dataclass(frozen=True)
class BlockBow:
    """Offset ``c (t - t0)^2`` along ``normal`` of the points at ``t = p . direction`` in
    ``[t_min, t_max]`` (the stretch it was measured on), along its tangent beyond."""

    direction: np.ndarray
    t0: float
    c: float
    t_min: float = -np.inf
    t_max: float = np.inf

    def covers(self, points: np.ndarray) -> bool:
        """Whether the points' stretch along the block is within ``REMEASURE`` of the measured one."""
        t = np.asarray(points, dtype=np.float64)[:, :2] @ self.direction
        margin = REMEASURE * (self.t_max - self.t_min)
        return bool(t.min() >= self.t_min - margin and t.max() <= self.t_max + margin)

    @property
    def normal(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def offset(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) displacement the bow gives points (N, 2+)."""
        t = np.asarray(points, dtype=np.float64)[:, :2] @ self.direction
        u = np.clip(t, self.t_min, self.t_max) - self.t0
        return np.outer(self.c * u * (u + 2.0 * (t - self.t0 - u)), self.normal)

    def straighten(self, points: np.ndarray) -> np.ndarray:
        out = np.array(points, dtype=np.float64, copy=True)
        out[:, :2] -= self.offset(out)
        return out

    def bend(self, points: np.ndarray) -> np.ndarray:
        out = np.array(points, dtype=np.float64, copy=True)
        out[:, :2] += self.offset(out)
        return out


def estimate_bow(points: np.ndarray, lines, min_plants: int, tolerance: float) -> BlockBow | None:
    """The common bow of ``lines`` (planting lines with ``plants`` indices into ``points`` (N, 2)), from
    those with at least ``min_plants`` plants; None when it is not significant, not common to them or
    smaller than half ``tolerance`` over the block."""
    long = [ln for ln in lines if len(ln.plants) >= min_plants]
    if len(long) < 2:
        return None
    dirs = np.array([ln.direction for ln in long])
    dirs *= np.sign(dirs @ dirs[int(np.argmax([len(ln.plants) for ln in long]))])[:, None]
    d = (dirs * np.array([len(ln.plants) for ln in long], float)[:, None]).sum(axis=0)
    d /= np.linalg.norm(d)
    n = np.array([-d[1], d[0]])
    t_all = np.concatenate([points[ln.plants] @ d for ln in long])
    t0 = 0.5 * float(t_all.min() + t_all.max())
    coef, var = [], []
    for ln in long:
        p = points[ln.plants]
        t, o = p @ d - t0, p @ n
        keep = np.ones(len(t), dtype=bool)
        for _ in range(3):
            basis = np.column_stack([np.ones(int(keep.sum())), t[keep], t[keep] ** 2])
            beta, *_ = np.linalg.lstsq(basis, o[keep], rcond=None)
            res = o - (beta[0] + beta[1] * t + beta[2] * t * t)
            s = float(np.sqrt(np.sum(res[keep] ** 2) / max(int(keep.sum()) - 3, 1)))
            new = np.abs(res) <= 2.5 * max(s, 1e-6)
            if np.array_equal(new, keep) or new.sum() < 6:
                break
            keep = new
        basis = np.column_stack([np.ones(int(keep.sum())), t[keep], t[keep] ** 2])
        cov = np.linalg.pinv(basis.T @ basis) * s * s
        coef.append(float(beta[2]))
        var.append(max(float(cov[2, 2]), 1e-18))
    coef, w = np.array(coef), 1.0 / np.array(var)
    c = float(np.sum(w * coef) / np.sum(w))
    se = float(np.sqrt(1.0 / np.sum(w)))
    q = float(np.sum(w * (coef - c) ** 2))
    half = 0.5 * float(t_all.max() - t_all.min())
    # the lines of a first fit scatter about the common bow more than their own errors say (pieces,
    # plants of a neighbour): the standard error widened by that overdispersion (random effects)
    se *= float(np.sqrt(max(1.0, q / (len(coef) - 1))))
    agree = float(np.mean(np.sign(coef) == np.sign(c)))
    if abs(c) < BOW_SIGMAS * se or agree < BOW_AGREE or abs(c) * half * half < 0.5 * tolerance:
        return None
    return BlockBow(direction=d, t0=t0, c=c, t_min=float(t_all.min()), t_max=float(t_all.max()))


def _dense(line, step: float) -> np.ndarray:
    """Points every ``step`` metres along a line's polyline (its ends when it has none)."""
    verts = line.vertices if line.vertices is not None and len(line.vertices) >= 2 else np.array([line.start,
                                                                                               line.end])
    at = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(verts, axis=0), axis=1))])
    s = np.linspace(0.0, at[-1], max(int(np.ceil(at[-1] / step)) + 1, 2))
    return np.column_stack([np.interp(s, at, verts[:, 0]), np.interp(s, at, verts[:, 1])])


def bent_line(line, points: np.ndarray, bow: BlockBow, step: float = BENT_STEP):
    """``line`` (a PlantingLine fitted to straightened points) put back on the bow: its polyline
    sampled every ``step`` metres and bent, its ends bent, its axis the TLS line of its plants at
    their own positions ``points`` (N, 2)."""
    ends = bow.bend(np.array([line.start, line.end]))
    return replace(line, line=tls_fit(points[line.plants])[0], start=ends[0], end=ends[1],
                   vertices=bow.bend(_dense(line, step)))


def bent_structure(lines, rows, sections, points: np.ndarray, bow: BlockBow):
    """Lines, rows and sections found on straightened plants, put back on the bow (``points``: the
    plants' own positions): the lines' polylines and ends, the ends of the rows' centre lines (a row
    keeps its two-point centre line: its node is at its lines' plants), the sections' outlines."""
    out_lines = [bent_line(ln, points, bow) for ln in lines]
    out_rows = [replace(r, centerline=bow.bend(r.centerline)) for r in rows]
    out_sections = [replace(s, polygon=bow.bend(s.polygon)) for s in sections]
    return out_lines, out_rows, out_sections
