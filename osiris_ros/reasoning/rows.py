"""Row detection (paper III-F): robot-navigable lanes between pairs of planting lines.

A pair of planting lines forms a row when the lines are parallel within ``parallel_tolerance_deg``
(or within 3 standard deviations of their fitted directions, for short lines of scattered plants),
their perpendicular distance lies in ``[spacing_min, spacing_max]``, they overlap along their
direction by at least ``min_overlap`` of the shorter one, and no other planting line runs between
them over that overlap.  A line can therefore be in two rows (one on each side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import angle_between
from .lines import PlantingLine


@dataclass
class RowConfig:
    spacing_min: float = 0.5
    """Smallest distance (m) between the two planting lines of a row."""
    spacing_max: float = 4.0
    """Largest distance (m) between the two planting lines of a row."""
    parallel_tolerance_deg: float = 5.0
    min_overlap: float = 0.3
    """Overlap along the lines, as a fraction of the shorter line."""


@dataclass
class Row:
    id: int
    lines: tuple[int, int]
    """Ids of the two planting lines (sorted)."""
    line_index: tuple[int, int]
    """Indices of the two lines in the list the rows were computed from."""
    centerline: np.ndarray
    """(2, 2) start and end of the lane's centre line over the overlap of its lines."""
    width: float
    """Distance between the two planting lines (m)."""

    @property
    def midpoint(self) -> np.ndarray:
        return self.centerline.mean(axis=0)


def _interval(line: PlantingLine, d: np.ndarray) -> tuple[float, float]:
    a, b = float(line.start @ d), float(line.end @ d)
    return min(a, b), max(a, b)


def find_rows(lines: list[PlantingLine], config: RowConfig | None = None,
              previous: list[Row] | None = None, next_id: int = 0) -> tuple[list[Row], int]:
    """Rows between the planting ``lines``; ids are kept from ``previous`` rows with the same pair
    of line ids, new rows get ids from ``next_id`` on.  Returns ``(rows, next_id)``."""
    cfg = config or RowConfig()
    tol = np.radians(cfg.parallel_tolerance_deg)
    n = len(lines)
    if n < 2:
        return [], next_id
    arr = np.array([ln.line for ln in lines])
    ang = angle_between(arr[:, None, :], arr[None, :, :])
    ends = np.array([[ln.start, ln.end] for ln in lines])
    prev_ids = {r.lines: r.id for r in (previous or [])}
    rows: list[Row] = []
    mids = np.array([ln.midpoint for ln in lines])
    sep = np.abs(mids @ arr[:, :2].T - arr[:, 2][None, :])  # sep[b, a]: midpoint of b to line a
    near = (np.minimum(sep, sep.T) <= cfg.spacing_max + np.maximum(sep, sep.T) * np.sin(tol))
    # parallel within the tolerance, or within 3 standard deviations of the two fitted directions
    # (TLS direction variance rms^2 / S_tt, S_tt ~ n L^2 / 12 for plants spread along the line)
    var = np.array([12.0 * ln.rms ** 2 / max(len(ln.plants) * ln.length ** 2, 1e-9) for ln in lines])
    ang_tol = np.minimum(np.maximum(tol, 3.0 * np.sqrt(var[:, None] + var[None, :])), np.radians(15.0))
    for i, j in np.argwhere(np.triu((ang < ang_tol) & near, k=1)):
        a, b = lines[i], lines[j]
        d = a.direction + (b.direction if a.direction @ b.direction >= 0 else -b.direction)
        d /= np.linalg.norm(d)
        nrm = np.array([-d[1], d[0]])
        (sa, ea), (sb, eb) = _interval(a, d), _interval(b, d)
        lo, hi = max(sa, sb), min(ea, eb)
        if hi - lo <= 0 or hi - lo < cfg.min_overlap * min(ea - sa, eb - sb):
            continue
        off_a = _offset_at(a, nrm, d, 0.5 * (lo + hi))
        off_b = _offset_at(b, nrm, d, 0.5 * (lo + hi))
        width = abs(off_b - off_a)
        if not cfg.spacing_min <= width <= cfg.spacing_max:
            continue
        parallel = ang[i] < ang_tol[i]
        if _line_between(arr, ends, (i, j), nrm, d, lo, hi, off_a, off_b, parallel, cfg.min_overlap):
            continue
        mid_off = 0.5 * (off_a + off_b)
        centre = np.array([d * lo + nrm * mid_off, d * hi + nrm * mid_off])
        pair = tuple(sorted((a.id, b.id)))
        rid = prev_ids.get(pair)
        if rid is None:
            rid, next_id = next_id, next_id + 1
        rows.append(Row(id=rid, lines=pair, line_index=(int(i), int(j)), centerline=centre, width=width))
    return rows, next_id


def _offset_at(line: PlantingLine, nrm: np.ndarray, d: np.ndarray, t: float) -> float:
    """Offset along ``nrm`` of the point of ``line`` whose coordinate along ``d`` is ``t``."""
    n = line.line[:2]
    # Points p = t d + s nrm on the line satisfy n.(t d + s nrm) = c.
    denom = float(n @ nrm)
    if abs(denom) < 1e-9:
        return float(line.midpoint @ nrm)
    return float((line.line[2] - t * (n @ d)) / denom)


def _line_between(arr, ends, pair, nrm, d, lo, hi, off_a, off_b, parallel, min_overlap) -> bool:
    """True when another parallel line overlaps the lane [lo, hi] and lies strictly between its lines.

    ``arr`` (L, 3) normal forms, ``ends`` (L, 2, 2) start/end points, ``parallel`` (L,) mask of lines
    parallel to the pair (vectorised over all lines)."""
    low, high = min(off_a, off_b), max(off_a, off_b)
    margin = 0.1 * (high - low)
    ts = ends @ d
    sc, ec = ts.min(axis=1), ts.max(axis=1)
    ov = np.minimum(hi, ec) - np.maximum(lo, sc)
    cand = parallel & (ov > 0) & (ov >= min_overlap * np.minimum(hi - lo, ec - sc))
    cand[list(pair)] = False
    if not np.any(cand):
        return False
    t = 0.5 * (np.maximum(lo, sc) + np.minimum(hi, ec))[cand]
    n = arr[cand, :2]
    denom = n @ nrm
    off_c = (arr[cand, 2] - t * (n @ d)) / np.where(np.abs(denom) < 1e-9, 1e-9, denom)
    return bool(np.any((off_c > low + margin) & (off_c < high - margin)))
