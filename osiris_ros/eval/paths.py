"""Path-graph (layer 2) metrics against a farm's ground truth (``ground_truth.json``: ``lanes`` with
centreline + width, ``lines`` polylines).

* ``clearance_ok``: fraction of path nodes whose clearance is >= the minimum;
* ``in_lanes``: fraction of path nodes inside a traversable lane (within half its width of the
  centreline, between its ends);
* ``crossing_edges``: path edges that cross a planting line (segment-polyline intersection);
* per driven lane (the trajectory runs along at least ``min_driven`` metres of it): the part of its
  driven length covered by one connected chain of path nodes inside the lane (``coverage``, best
  component), the number of components, and the longest stretch that chain leaves uncovered.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class LaneCoverage:
    id: int
    kind: str
    driven: tuple[float, float]  # along-centreline interval the robot drove [m]
    coverage: float  # fraction of the driven interval spanned by the best connected chain
    components: int  # connected components of path nodes inside the lane
    max_gap: float  # longest stretch of the driven interval the best chain leaves uncovered [m]
    nodes: int


@dataclass(frozen=True)
class PathMetrics:
    nodes: int
    edges: int
    clearance_ok: float
    in_lanes: float
    crossing_edges: int
    lanes: list[LaneCoverage] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def project(xy: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance to the polyline, arc length of the projection, whether the projection falls strictly
    between the polyline's ends) of (N, 2) points."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(polyline, dtype=np.float64)
    a, b = p[:-1], p[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    cum = np.r_[0.0, np.cumsum(seg_len)]
    t_raw = ((xy[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum(seg_len**2, 1e-12)[None]
    t = np.clip(t_raw, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(xy[:, None, :] - foot, axis=2)
    k = np.argmin(d, axis=1)
    rows = np.arange(len(xy))
    s = cum[k] + t[rows, k] * seg_len[k]
    tk = t_raw[rows, k]
    between = ~(((k == 0) & (tk < 0)) | ((k == len(ab) - 1) & (tk > 1)))
    return d[rows, k], s, between


def lane_membership(xy: np.ndarray, lanes: list[dict]) -> np.ndarray:
    """(N, L) bool: point inside lane l (within half its width of the centreline, between its ends)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((len(xy), len(lanes)), dtype=bool)
    for j, lane in enumerate(lanes):
        d, _, between = project(xy, np.asarray(lane["centerline"], dtype=np.float64))
        out[:, j] = between & (d <= float(lane["width"]) / 2)
    return out


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    ab, ac = b - a, c - a
    cross = ab[..., 0] * ac[..., 1] - ab[..., 1] * ac[..., 0]
    return np.sign(cross)


def segments_cross(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """(N, M) bool: segment p0[i]-p1[i] properly crosses segment q0[j]-q1[j] (2D)."""
    P0, P1 = p0[:, None, :], p1[:, None, :]  # noqa: N806
    Q0, Q1 = q0[None], q1[None]  # noqa: N806
    return ((_orient(P0, P1, Q0) * _orient(P0, P1, Q1) < 0)
            & (_orient(Q0, Q1, P0) * _orient(Q0, Q1, P1) < 0))


def crossing_edges(positions: dict[int, np.ndarray], edges, lines: list[dict]) -> list[tuple[int, int]]:
    """Path edges (id pairs) that cross any planting line's polyline."""
    edges = [tuple(e) for e in edges]
    if not edges or not lines:
        return []
    p0 = np.array([positions[a][:2] for a, _ in edges], dtype=np.float64)
    p1 = np.array([positions[b][:2] for _, b in edges], dtype=np.float64)
    segs = [np.asarray(ln["points"], dtype=np.float64) for ln in lines]
    q0 = np.concatenate([s[:-1] for s in segs])
    q1 = np.concatenate([s[1:] for s in segs])
    hit = segments_cross(p0, p1, q0, q1).any(axis=1)
    return [e for e, h in zip(edges, hit, strict=True) if h]


def _components(ids: list[int], edges: list[tuple[int, int]]) -> list[list[int]]:
    parent = {i: i for i in ids}

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        if a in parent and b in parent:
            parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for i in ids:
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())


def lane_coverage(positions: dict[int, np.ndarray], edges, lane: dict,
                  driven: tuple[float, float]) -> LaneCoverage:
    """How much of the driven interval of ``lane`` one connected chain of path nodes spans: the chain
    is a connected component of the nodes inside the lane, with the edges that leave the lane
    counted up to the lane's end (a lane's chain runs on into the headland)."""
    centre = np.asarray(lane["centerline"], dtype=np.float64)
    half = float(lane["width"]) / 2
    ids = sorted(positions)
    if ids:
        xy = np.array([positions[i][:2] for i in ids], dtype=np.float64)
        d, s, between = project(xy, centre)
        inside = between & (d <= half)
    else:
        inside, s = np.zeros(0, bool), np.zeros(0)
    along = {i: float(si) for i, si in zip(ids, s, strict=True)}
    lane_ids = [i for i, k in zip(ids, inside, strict=True) if k]
    in_lane = set(lane_ids)
    lane_edges = [(a, b) for a, b in edges if a in in_lane or b in in_lane]
    comps = _components(lane_ids + sorted({i for e in lane_edges for i in e} - in_lane), lane_edges)
    lo, hi = driven
    best_cov, best_gap = 0.0, hi - lo
    for comp in comps:
        members = set(comp)
        if not members & in_lane:
            continue
        spans = [sorted((along[a], along[b])) for a, b in lane_edges if a in members]
        spans += [(along[i], along[i]) for i in members & in_lane]
        ivs = sorted((max(lo, a), min(hi, b)) for a, b in spans if b >= lo and a <= hi)
        covered, gap, reach = 0.0, 0.0, lo
        for a, b in ivs:
            gap = max(gap, a - reach)
            if b > reach:
                covered += b - max(a, reach)
                reach = b
        gap = max(gap, hi - reach)
        cov = covered / max(hi - lo, 1e-9)
        if cov > best_cov:
            best_cov, best_gap = cov, gap
    return LaneCoverage(int(lane["id"]), str(lane.get("kind", "row")), (float(lo), float(hi)),
                        float(best_cov), sum(1 for c in comps if set(c) & in_lane), float(best_gap),
                        len(lane_ids))


def driven_intervals(trajectory_xy: np.ndarray, lanes: list[dict], min_driven: float = 2.0
                     ) -> dict[int, tuple[float, float]]:
    """Lane id -> along-centreline interval [m] the trajectory covers inside that lane (if >= min)."""
    traj = np.asarray(trajectory_xy, dtype=np.float64).reshape(-1, 2)
    out = {}
    for lane in lanes:
        d, s, between = project(traj, np.asarray(lane["centerline"], dtype=np.float64))
        inside = between & (d <= float(lane["width"]) / 2)
        if inside.sum() < 2:
            continue
        lo, hi = float(s[inside].min()), float(s[inside].max())
        if hi - lo >= min_driven:
            out[int(lane["id"])] = (lo, hi)
    return out


def path_metrics(positions: dict[int, np.ndarray], clearance: dict[int, float], edges, truth: dict,
                 min_clearance: float, trajectory_xy: np.ndarray | None = None,
                 min_driven: float = 2.0, kinds: tuple[str, ...] = ("row",)) -> PathMetrics:
    """All the metrics above for a path graph (``positions``/``clearance`` keyed by node id,
    ``edges`` id pairs); lanes of ``kinds`` driven by ``trajectory_xy`` get a coverage entry."""
    ids = sorted(positions)
    lanes = truth.get("lanes", [])
    n = len(ids)
    xy = np.array([positions[i][:2] for i in ids], dtype=np.float64).reshape(-1, 2)
    in_lanes = float(lane_membership(xy, lanes).any(axis=1).mean()) if n and lanes else 0.0
    ok = float(np.mean([clearance[i] >= min_clearance - 1e-6 for i in ids])) if n else 0.0
    edges = [tuple(e) for e in edges]
    cross = crossing_edges(positions, edges, truth.get("lines", []))
    cov = []
    if trajectory_xy is not None:
        driven = driven_intervals(trajectory_xy, lanes, min_driven)
        for lane in lanes:
            if int(lane["id"]) in driven and lane.get("kind", "row") in kinds:
                cov.append(lane_coverage(positions, edges, lane, driven[int(lane["id"])]))
    return PathMetrics(n, len(edges), ok, in_lanes, len(cross), cov)
