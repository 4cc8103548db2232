"""Alleys: the stretches that the planting lines of a block leave empty together (paper III-G's
sections are separated by them).

A gap of missing plants inside one line is bridged; an alley is one stretch across the rows: a cross
track or headland strip that every neighbouring line shares at the same place.  :func:`cut_at_alleys`
cuts the chained planting lines there (a piece grown over the alley's clutter bridges it), and
:func:`shared_stretch` and :func:`side_levels` are the same test for the chaining of pieces across a
gap (``lines._bridged``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import poisson

from .geometry import angle_between, distances, lateral, median, planting_line_distances, tls_fit

if TYPE_CHECKING:
    from .lines import LineFitConfig, PlantingLine
    from .scale import LineScale


ALLEY_P = 0.01
"""A stretch of a planting line is empty when so few of its plants lie in it that, at the line's median
step, fewer would be seen by chance with at most this probability (Poisson; :func:`_empty_stretches`)."""


def cut_at_alleys(points: np.ndarray, segments, chains: list[list[int]], lines: list[PlantingLine],
                  cfg: LineFitConfig, scale: LineScale) -> list[list[tuple[np.ndarray, np.ndarray]]] | None:
    """The lines (``lines[c]`` chains pieces ``chains[c]`` of ``segments``) cut where an alley crosses
    the block: the pieces of each line, ``[(piece line, plant indices)]``, or None where no alley cuts.

    An alley is a stretch that the lines of a block share empty: a stretch of a line longer than
    ``gap_spacings`` in-row spacings (the line's median step, if longer) and empty
    (:func:`_empty_stretches`: a few clutter plants at most), which the lines around it leave empty
    too (:func:`_alley_around`: parallel within 15 deg, most of the levels beside it).
    :func:`chain_segments` compares a gap with the nearest pieces only, and a piece grown over the
    clutter of the alley bridges it (the vineyard's 13 m cross alley, 20 % clutter: most runs had a
    row or two through it, and one section), so the test is made again on the chained lines, with
    two levels on each side.  The plants in the stretch leave the line; a part with fewer than
    ``min_line_plants`` plants goes."""
    if len(lines) < 3 or scale.line_spacing <= 0:
        return None
    arr = np.array([ln.line for ln in lines])
    ang = angle_between(arr[:, None, :], arr[None, :, :]) <= np.radians(15.0)
    on_axis = [_on_axis(points, ln, scale) for ln in lines]
    cut = False
    out = []
    for c, ln in enumerate(lines):
        d = ln.direction
        nrm = np.array([-d[1], d[0]])
        step = max(scale.spacing, ln.plant_spacing)
        least = cfg.gap_spacings * step
        near = np.flatnonzero(ang[c])
        gaps = [g for g in _empty_stretches(np.sort(on_axis[c] @ d), step, least)
                if _alley_around(on_axis, lines, c, near, d, nrm, g, least, scale) is not None]
        if not gaps:  # none empty enough by itself: an alley the lines beside it show
            gaps = _alleys_around(on_axis, lines, c, near, d, nrm, step, least, scale)
        pieces = [segments[k] for k in chains[c]]
        if not gaps:
            out.append(pieces)
            continue
        cut = True
        edges = [-np.inf, *(x for g in gaps for x in g), np.inf]
        for lo, hi in zip(edges[::2], edges[1::2], strict=True):
            part = [(pl, idx[(points[idx] @ d >= lo) & (points[idx] @ d <= hi)]) for pl, idx in pieces]
            part = [(pl, idx) for pl, idx in part if len(idx)]
            if sum(len(idx) for _, idx in part) >= cfg.min_line_plants:
                out.append(part)
    return out if cut else None


SHARED_ALLEY_P = 0.05
"""Where the lines around a line share an alley (:func:`_alleys_around`), the line's own stretch there
is empty when a line at its median step would show as few plants with at most this probability."""


def _alleys_around(on_axis: list[np.ndarray], lines: list[PlantingLine], c: int, near: np.ndarray,
                   d: np.ndarray, nrm: np.ndarray, step: float, least: float,
                   scale: LineScale) -> list[tuple[float, float]]:
    """The alleys of the lines around line ``c`` that its own plants do not rule out: the part of each
    empty stretch of a line beside it (:func:`_empty_stretches`) that the lines around leave empty
    together (:func:`_alley_around`), where line ``c`` holds so few plants on the straight line
    across it (:func:`_on_bridge`) that a line at its ``step`` would show as few with probability
    under ``SHARED_ALLEY_P`` -- overlapping ones merged.  A line grown
    through the alley over two or three clutter plants on its axis leaves no stretch empty enough by
    itself (:data:`ALLEY_P`), so the rows either side of it decide."""
    own_pts = on_axis[c]
    t = np.sort(own_pts @ d)
    mid = 0.5 * float(t[0] + t[-1])
    own = lateral(lines[c].line, d, nrm, mid)
    reach = 2.5 * scale.line_spacing  # the lines _alley_around compares
    found = []
    for k in near:
        tk = np.sort(on_axis[k] @ d)
        if k == c or len(tk) < 2 or abs(lateral(lines[k].line, d, nrm, mid) - own) > reach:
            continue
        for a, b in _empty_stretches(tk, max(scale.spacing, lines[k].plant_spacing), least):
            a, b = max(a, float(t[0])), min(b, float(t[-1]))
            if b - a <= least:
                continue
            shared = _alley_around(on_axis, lines, c, near, d, nrm, (a, b), least, scale)
            if shared is None:
                continue
            m = _on_bridge(own_pts, d, *shared, scale.tolerance)
            if poisson.cdf(m, (shared[1] - shared[0]) / step) < SHARED_ALLEY_P:
                found.append(shared)
    return _merged(found)


BRIDGE_PLANTS = 3
"""Plants on each side of a stretch that the line across it is fitted to (:func:`_on_bridge`)."""


def _on_bridge(p: np.ndarray, d: np.ndarray, a: float, b: float, tol: float) -> int:
    """How many of a line's plants ``p`` lie in its stretch ``(a, b)`` along ``d`` and within ``tol`` of
    the straight line through its ``BRIDGE_PLANTS`` nearest plants on each side: the line the row would
    follow across the stretch.  A line's polyline bends to pass through the clutter it was grown over
    (the vineyard's cross alley: clutter 0.5-1.5 m off the row on the axis of a line through it), so
    counting the plants on its axis there would see a row where the rows beside it show an alley.
    With fewer than two plants on either side, every plant in the stretch counts."""
    t = p @ d
    inside = (t > a) & (t < b)
    before, after = np.flatnonzero(t <= a), np.flatnonzero(t >= b)
    if len(before) < 2 or len(after) < 2:
        return int(np.count_nonzero(inside))
    ends = np.r_[before[np.argsort(t[before])[-BRIDGE_PLANTS:]], after[np.argsort(t[after])[:BRIDGE_PLANTS]]]
    bridge, _ = tls_fit(p[ends])
    return int(np.count_nonzero(distances(p[inside], bridge[None])[:, 0] <= tol))


def _empty_stretches(t: np.ndarray, step: float, least: float) -> list[tuple[float, float]]:
    """The empty stretches along a line with plants at ``t`` (sorted) and median ``step``: from a plant
    to one up to three plants on, longer than ``least``, and holding so few plants that a line at that
    step would show as few with probability below ``ALLEY_P`` (Poisson) -- overlapping ones merged;
    each stretch ends at the plants that bound it."""
    found = []
    for m in range(3):  # plants inside the stretch
        if len(t) < m + 2:
            break
        lo, hi = t[: len(t) - m - 1], t[m + 1:]
        long_ = np.flatnonzero(hi - lo > least)  # most lines have none: no Poisson call
        if long_.size:
            keep = long_[poisson.cdf(m, (hi[long_] - lo[long_]) / step) < ALLEY_P]
            found += list(zip(lo[keep].tolist(), hi[keep].tolist(), strict=True))
    return _merged(found)


def _merged(stretches: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """``stretches`` (start, end) in order, overlapping ones merged into one."""
    out: list[list[float]] = []
    for a, b in sorted(stretches):
        if out and a < out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _alley_around(on_axis: list[np.ndarray], lines: list[PlantingLine], c: int, near: np.ndarray,
                  d: np.ndarray, nrm: np.ndarray, gap: tuple[float, float], least: float,
                  scale: LineScale) -> tuple[float, float] | None:
    """The part of the stretch ``(g0, g1)`` along ``d`` of line ``c`` that the lines ``near`` it
    (parallel to it; ``on_axis[k]``: the plants on line k's axes, :func:`_on_axis`) leave empty
    together, or None where they do not (:func:`cut_at_alleys`).  The lines at one offset from
    line ``c`` (within twice the tolerance, or a quarter of the offset) are one level; of the two
    nearest levels on each side (within 2.5 line spacings) with plants on both sides of the
    stretch, at least two and more than half leave one stretch of it longer than ``least`` empty,
    the same for all of them (:func:`_empty_stretches`, :func:`shared_stretch`): that is the alley,
    narrower than the gap of any one line (which runs on to its next plant, and 30 % may be missing)."""
    g0, g1 = gap
    mid = 0.5 * (g0 + g1)
    own = lateral(lines[c].line, d, nrm, mid)
    sides: dict[int, list[tuple[float, int]]] = {1: [], -1: []}
    for k in near:
        off = lateral(lines[k].line, d, nrm, mid) - own
        if k != c and 2.0 * scale.tolerance < abs(off) <= 2.5 * scale.line_spacing:
            sides[1 if off > 0 else -1].append((abs(off), int(k)))
    empty = []
    for level in (lv for cands in sides.values() for lv in side_levels(cands, scale.tolerance)):
        t = np.sort(np.concatenate([on_axis[k] @ d for k in level]))
        if t[0] >= g0 or t[-1] <= g1:
            continue  # not beside the stretch on both of its sides
        step = max(scale.spacing, median(np.diff(t)))
        empty.append([(max(a, g0), min(b, g1)) for a, b in _empty_stretches(t, step, least)
                      if b > g0 and a < g1])
    lo, hi = shared_stretch(empty, max(2, len(empty) // 2 + 1))
    return (lo, hi) if hi - lo > least else None


def shared_stretch(stretches: list[list[tuple[float, float]]], need: int) -> tuple[float, float]:
    """(start, end) of the longest stretch that at least ``need`` of the lines (each its list of
    disjoint stretches) leave empty together, (0, 0) where there is none: an alley is one place
    across the rows, not a gap here in one line and there in the next."""
    ends = sorted({x for own in stretches for ab in own for x in ab})
    best, start = (0.0, 0.0), None
    for a, b in zip(ends[:-1], ends[1:], strict=True):
        m = 0.5 * (a + b)
        if sum(any(lo <= m <= hi for lo, hi in own) for own in stretches) >= need:
            start = a if start is None else start
            if b - start > best[1] - best[0]:
                best = (start, b)
        else:
            start = None
    return best


def _on_axis(points: np.ndarray, ln: PlantingLine, scale: LineScale) -> np.ndarray:
    """The plants of line ``ln`` within the tolerance of its polyline (the axes of its straight
    pieces): a piece grown over an alley walks over the clutter there, each point steering the end
    line that takes the next, and that clutter lies off the axis of the piece."""
    p = points[ln.plants]
    return p[planting_line_distances(p, ln) <= scale.tolerance]


def side_levels(cands: list[tuple[float, int]], tol: float) -> list[list[int]]:
    """The two nearest levels of the lines on one side of a line (``(offset, line)`` pairs): the lines
    within twice the tolerance, or a quarter of the offset, of the nearest one, then of the next."""
    cands = sorted(cands)
    out = []
    while cands and len(out) < 2:
        near = cands[0][0]
        band = [k for o, k in cands if o <= near + max(2.0 * tol, 0.25 * near)]
        out.append(band)
        cands = [c for c in cands if c[1] not in band]
    return out
