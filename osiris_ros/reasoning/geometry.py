"""2D line geometry shared by the reasoning stages (paper III-E, III-F).

A line is kept in Hessian normal form ``n . p = c`` with a unit normal ``n``; its direction is
``d = (-n_y, n_x)``.  Arrays of lines are ``(L, 3)`` float arrays ``[n_x, n_y, c]``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .lines import PlantingLine

SUPPORT_SLACK = 1e-4
"""Slack (m) of a support's ends, far below any plant spacing: ``t`` of a support's end plant computed
again (another BLAS kernel or thread count; the float32 extents of consensus refits) differs from the
extent in the last bits, and without slack that plant, at exactly the margin 0 of the support it
defines, falls in or out by rounding (an inlier count flips by one)."""


def as_points2d(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Return ``points`` as a float ``(N, 2)`` array (the bird's-eye view of (N, >=2) input)."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f"{name}: expected an (N, 2) or (N, 3) array of positions, got shape {arr.shape}")
    if not np.all(np.isfinite(arr[:, :2])):
        raise ValueError(f"{name}: positions must be finite")
    return arr[:, :2]


def median(values: np.ndarray) -> float:
    """``np.median`` of a 1-D array of finite values (the same number), without its any-axis
    machinery: ~30 us a call, and the line loop takes medians of a few hundred values many times."""
    v = np.asarray(values, dtype=float).ravel()
    m = len(v) // 2
    if not len(v):
        return float("nan")
    if len(v) % 2:
        return float(np.partition(v, m)[m])
    part = np.partition(v, (m - 1, m))
    return float((part[m - 1] + part[m]) / 2.0)


def line_through(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Lines through point pairs ``p[k], q[k]`` ((K, 2) each) as (K, 3) normal-form rows.

    Degenerate pairs (coincident points) give a zero row, which callers drop."""
    d = np.asarray(q, float) - np.asarray(p, float)
    norm = np.linalg.norm(d, axis=1)
    ok = norm > 1e-9
    n = np.zeros_like(d)
    n[ok, 0] = -d[ok, 1] / norm[ok]
    n[ok, 1] = d[ok, 0] / norm[ok]
    c = np.einsum("ij,ij->i", n, p)
    return np.column_stack([n, c])


def canonical(lines: np.ndarray) -> np.ndarray:
    """Flip signs so every normal has a non-negative angle in [0, pi): a unique form per line."""
    lines = np.array(lines, dtype=float, copy=True).reshape(-1, 3)
    flip = (lines[:, 1] < 0) | ((lines[:, 1] == 0) & (lines[:, 0] < 0))
    lines[flip] *= -1.0
    return lines


def distances(points: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Absolute point-to-line distances, (N, L)."""
    d = points @ lines[:, :2].T
    d -= lines[:, 2]  # in place: an (N, L) temporary less on the hot path (same values)
    return np.abs(d, out=d)


def _beyond_support(points: np.ndarray, lines: np.ndarray, extents: np.ndarray, margin: float) -> np.ndarray:
    """(N, L) mask of the points beyond each line's support ``extents`` by more than ``margin`` (+
    ``SUPPORT_SLACK``)."""
    t = points @ direction(lines).T
    reach = margin + SUPPORT_SLACK
    out = t < extents[:, 0] - reach
    out |= t > extents[:, 1] + reach
    return out


def local_distances(points: np.ndarray, lines: np.ndarray, extents: np.ndarray | None,
                    margin: float = 0.0) -> np.ndarray:
    """Point-to-line distances (N, L) of lines with a support: ``extents[l] = (t_lo, t_hi)`` along
    ``direction(lines[l])``; a point beyond the support by more than ``margin`` is at infinity.  A
    support's own end plants are inside it whatever the rounding of ``t`` (``SUPPORT_SLACK``)."""
    d = distances(points, lines)
    if extents is None or len(lines) == 0:
        return d
    np.putmask(d, _beyond_support(points, lines, extents, margin), np.inf)
    return d


def local_inliers(points: np.ndarray, lines: np.ndarray, extents: np.ndarray | None, margin: float,
                  band: float) -> np.ndarray:
    """(N, L) mask ``local_distances(points, lines, extents, margin) < band``, without the (N, L)
    distances at infinity (the mask alone is what a consensus count needs)."""
    inl = distances(points, lines) < band
    if extents is not None and len(lines):
        inl &= ~_beyond_support(points, lines, extents, margin)
    return inl


def support_extents(points: np.ndarray, lines: np.ndarray, members: list[np.ndarray]) -> np.ndarray:
    """(L, 2) extent along each line's direction of its member points ``members[l]``."""
    out = np.zeros((len(lines), 2))
    sizes = np.array([len(idx) for idx in members], dtype=np.int64)
    has = np.flatnonzero(sizes)
    if not has.size:
        return out
    flat = np.concatenate([np.asarray(members[k], dtype=np.int64) for k in has])
    owner = np.repeat(has, sizes[has])
    d = direction(lines)
    t = points[flat, 0] * d[owner, 0] + points[flat, 1] * d[owner, 1]
    first = np.r_[0, np.cumsum(sizes[has])[:-1]]
    out[has, 0] = np.minimum.reduceat(t, first)
    out[has, 1] = np.maximum.reduceat(t, first)
    return out


def support_midpoints(lines: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """(L, 2) midpoints of the supports ``extents`` ((L, 2) along each line's direction)."""
    return lines[:, :2] * lines[:, 2:3] + direction(lines) * extents.mean(axis=1, keepdims=True)


def direction(lines: np.ndarray) -> np.ndarray:
    """Unit directions (L, 2) of normal-form lines."""
    out = np.empty((len(lines), 2))
    out[:, 0] = -lines[:, 1]
    out[:, 1] = lines[:, 0]
    return out


def line_direction(line: np.ndarray) -> np.ndarray:
    """Unit direction (2,) of one normal-form line (:func:`direction` of a single line)."""
    return np.array([-line[1], line[0]], dtype=float)


def tls_lines(groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through each of G point sets of M >= 2 points ((G, M, 2)).

    Returns ``(lines (G, 3), rms (G,))``: each normal is the eigenvector of its scatter matrix with
    the smallest eigenvalue (orthogonal regression), ``rms`` the root-mean-square orthogonal residual."""
    centroid = groups.mean(axis=1)
    centred = groups - centroid[:, None, :]
    evals, evecs = np.linalg.eigh(np.swapaxes(centred, 1, 2) @ centred)
    n = evecs[:, :, 0]
    lines = canonical(np.column_stack([n, np.einsum("ij,ij->i", n, centroid)]))
    return lines, np.sqrt(np.maximum(evals[:, 0], 0.0) / groups.shape[1])


def tls_fit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares line through ``points`` (M >= 2, (M, 2)): ``(line[3], rms)``, as
    :func:`tls_lines` of one set, the 2 x 2 eigenproblem in closed form (the major axis of the
    scatter is at ``atan2(2 s_xy, s_xx - s_yy) / 2``; a few scalar steps instead of a batched eigh,
    for the many single sets of the line loop)."""
    p = np.asarray(points, dtype=float)
    c = p.mean(axis=0)
    q = p - c
    x, y = q[:, 0], q[:, 1]
    theta = 0.5 * math.atan2(2.0 * float(x @ y), float(x @ x) - float(y @ y))
    nx, ny = -math.sin(theta), math.cos(theta)
    if ny < 0 or (ny == 0 and nx < 0):  # canonical sign
        nx, ny = -nx, -ny
    r = x * nx + y * ny
    return np.array([nx, ny, nx * float(c[0]) + ny * float(c[1])]), math.sqrt(float(r @ r) / len(p))


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unsigned angle (rad, in [0, pi/2]) between undirected lines; broadcasts over leading axes."""
    cos = np.abs(np.sum(np.asarray(a)[..., :2] * np.asarray(b)[..., :2], axis=-1))
    return np.arccos(np.clip(cos, 0.0, 1.0))


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, L) distance of each point (N, 2) to each segment from ``a[l]`` to ``b[l]`` ((L, 2) each)."""
    ab = b - a
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(((points[:, None, :] - a[None]) * ab[None]).sum(axis=2) / den, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - foot) ** 2).sum(axis=2))


def polyline_distances(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to the polyline through ``vertices`` (K >= 2, (K, 2))."""
    return segment_distances(points, vertices[:-1], vertices[1:]).min(axis=1)


def lateral(line: np.ndarray, d: np.ndarray, nrm: np.ndarray, t: float | np.ndarray) -> float | np.ndarray:
    """Coordinate along ``nrm`` of the point of ``line`` whose coordinate along ``d`` is ``t``; for
    (P, 3) lines, (P, 2) directions and normals and (P,) ``t``, one coordinate per row."""
    n = np.asarray(line)[..., :2]
    denom = np.einsum("...k,...k->...", n, nrm)
    denom = np.where(np.abs(denom) > 1e-9, denom, 1e-9)
    out = (np.asarray(line)[..., 2] - t * np.einsum("...k,...k->...", n, d)) / denom
    return out if out.ndim else float(out)


def planting_line_distances(p: np.ndarray, line: PlantingLine) -> np.ndarray:
    """Distances of points ``p`` to a planting line: to its polyline through its pieces (a long line
    bends away from its one straight axis), beyond its ends to the axis."""
    d = np.abs(p @ line.line[:2] - line.line[2])
    if line.vertices is None or len(line.vertices) < 2:
        return d
    t = p @ line.direction
    lo, hi = sorted((float(line.start @ line.direction), float(line.end @ line.direction)))
    inside = (t >= lo) & (t <= hi)
    d[inside] = polyline_distances(p[inside], line.vertices)
    return d
