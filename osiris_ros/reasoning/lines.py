"""Planting-line detection (paper III-E): hypotheses -> CORAL -> labels -> TLS refit -> iterate.

Each round solves the CORAL relaxation over the current hypotheses, labels every plant by the argmax
of its relaxed weights, refits every used line by total least squares on its plants, splits a line
where consecutive plants are farther apart than ``line_gap`` (a headland or a track crossing the
line), drops lines with fewer than ``min_line_plants`` plants, and re-samples hypotheses around the
lines and for the plants left unexplained.  Calls are warm-started from the previous solution
(previous lines are hypotheses, previous labels the initial primal) and line ids are kept stable by
matching the new lines to the previous ones (direction, offset, overlap).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .coral import CoralConfig, build_problem, knn_graph, solve
from .geometry import angle_between, as_points2d, direction, distances, tls_fit
from .hypotheses import refine_by_consensus, sample_nearby_pairs, sample_within_groups, suppress_duplicates


@dataclass
class LineFitConfig:
    """Parameters of the line-fitting loop (lengths in metres, angles in degrees)."""

    coral: CoralConfig = field(default_factory=CoralConfig)
    hypotheses_per_plant: float = 0.3
    """Cold start: number of sampled hypotheses per plant."""
    explore_fraction: float = 0.005
    """Warm start: fraction of plants used as anchors of fresh hypotheses anyway."""
    pair_neighbours: int = 3
    """A hypothesis joins a plant to one of its ``pair_neighbours`` nearest plants."""
    resample_per_line: int = 2
    """Wide-baseline hypotheses re-sampled inside each current line per round."""
    refine_iterations: int = 6
    """Consensus refits of each sampled hypothesis before CORAL (local optimisation)."""
    refine_window: float = 3.0
    """Initial consensus window radius, in median plant spacings (doubles every refit)."""
    max_rounds: int = 6
    converged_fraction: float = 0.002
    """The loop stops when fewer than this fraction of the plants change line between rounds."""
    line_gap: float = 5.0
    """Largest gap between consecutive plants inside one planting line."""
    min_line_plants: int = 4
    duplicate_shared: float = 0.5
    """A hypothesis sharing more than this fraction of its inliers with a better one is dropped."""
    match_angle_deg: float = 5.0
    """Line-id matching across calls: largest direction change of one line."""
    seed: int = 0


@dataclass
class PlantingLine:
    """A planting-line model: 2D line (normal form), the extent of its plants and its plants."""

    id: int
    line: np.ndarray
    """(3,) unit normal and offset, ``n . p = c``."""
    start: np.ndarray
    end: np.ndarray
    plants: np.ndarray
    """Indices (into the fitted plant array) of the plants on this line, ordered along it."""
    rms: float
    plant_spacing: float
    """Median distance between consecutive plants along the line."""
    vertices: np.ndarray | None = None
    """(K, 2) polyline through the line's straight pieces (a long line may bend gently)."""

    @property
    def direction(self) -> np.ndarray:
        return direction(self.line[None])[0]

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    @property
    def midpoint(self) -> np.ndarray:
        return 0.5 * (self.start + self.end)


@dataclass
class LineFitState:
    """What a call leaves for the next one (warm start and id matching)."""

    lines: list[PlantingLine]
    point_keys: np.ndarray
    line_of_point: np.ndarray
    """Line id per key, ``-1`` for plants left unexplained."""
    next_id: int
    segments: np.ndarray
    """(S, 3) straight pieces of the last solution (the CORAL labels), warm-start hypotheses."""
    segment_of_point: np.ndarray
    """Segment index per key, ``-1`` for plants left unexplained."""


@dataclass
class LineFitResult:
    lines: list[PlantingLine]
    labels: np.ndarray
    """(N,) index into ``lines`` per plant, ``-1`` = not on any line (outlier / clutter)."""
    state: LineFitState
    rounds: int
    iterations: int
    energy: float


def fit_lines(points: np.ndarray, config: LineFitConfig | None = None,
              previous: LineFitState | None = None, point_keys: np.ndarray | None = None) -> LineFitResult:
    """Fit planting lines to 2D plant positions ``points`` (N, 2) (or (N, 3), z ignored).

    ``point_keys`` are stable plant ids (default: indices) used to warm-start from ``previous``."""
    cfg = config or LineFitConfig()
    pts = as_points2d(points)
    n = len(pts)
    keys = np.arange(n) if point_keys is None else np.asarray(point_keys)
    if keys.shape != (n,):
        raise ValueError(f"point_keys: expected {n} keys, got shape {keys.shape}")
    rng = np.random.default_rng(cfg.seed)
    cc = cfg.coral
    if n < max(cfg.min_line_plants, 2):
        return finish_fit([], np.full(n, -1), keys, previous, 0, 0, 0.0, cfg)
    tree = cKDTree(pts)
    spacing = max(float(np.median(tree.query(pts, k=2)[0][:, 1])), 1e-3)
    graph = knn_graph(pts, cc.neighbours)

    # Round-0 hypotheses and initial labels.
    warm = previous is not None and len(previous.segments) > 0
    labels = np.full(n, -1, dtype=np.int64)
    if warm:
        seg_lines = previous.segments
        order = np.argsort(previous.point_keys)
        pos = np.clip(np.searchsorted(previous.point_keys, keys, sorter=order), 0, len(order) - 1)
        found = previous.point_keys[order[pos]] == keys if len(order) else np.zeros(n, bool)
        labels = np.where(found, previous.segment_of_point[order[pos]] if len(order) else -1, -1)
        # Fresh hypotheses only where plants are new and no current line explains them (plants
        # already judged clutter in the previous call are not re-sampled), plus a few explorers.
        d_prev = distances(pts, seg_lines).min(axis=1)
        unexplained = np.flatnonzero(~found & (d_prev > cc.outlier_cost))
        explore = rng.choice(n, size=int(np.ceil(cfg.explore_fraction * n)), replace=False)
        anchors = np.union1d(unexplained, explore)
    else:
        seg_lines = np.zeros((0, 3))
        n_h = max(int(np.ceil(cfg.hypotheses_per_plant * n)), 1)
        anchors = rng.choice(n, size=min(n_h, n), replace=False)
    groups = [np.flatnonzero(labels == i) for i in range(len(seg_lines))]

    total_it, energy, rounds = 0, 0.0, 0
    segments: list[tuple[np.ndarray, np.ndarray]] = []
    for rounds in range(1, cfg.max_rounds + 1):
        h_lines, h_mid = sample_nearby_pairs(pts, anchors, rng, cfg.pair_neighbours, tree)
        # Lines carried over from the previous call are already refined: re-sample them only
        # after a round that changed the solution.
        per_line = 0 if warm and rounds == 1 else cfg.resample_per_line
        r_lines, r_mid = sample_within_groups(pts, groups, per_line, rng)
        new_lines, _, new_cnt = refine_by_consensus(
            pts, np.vstack([r_lines, h_lines]), np.vstack([r_mid, h_mid]), cc.outlier_cost,
            cfg.refine_window * spacing, cfg.refine_iterations, cfg.min_line_plants)
        hyp = np.vstack([seg_lines, new_lines])
        score = np.r_[np.full(len(seg_lines), n + 1.0), new_cnt]
        keep = suppress_duplicates(pts, hyp, score, cc.outlier_cost, cfg.duplicate_shared)
        # Current lines first, so their labels survive as the warm start.
        keep = np.sort(keep)
        remap = np.full(len(hyp), -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        hyp = hyp[keep]
        problem = build_problem(pts, hyp, cc, graph)
        u0 = _initial_primal(problem, np.where(labels >= 0, remap[np.maximum(labels, 0)], -1))
        sol = solve(problem, cc, u0=u0)
        total_it += sol.iterations
        energy = sol.energy
        new_segments = segments_from_labels(pts, sol.labels, len(hyp), cfg)
        new_labels = np.full(n, -1, dtype=np.int64)
        for s, (_, idx) in enumerate(new_segments):
            new_labels[idx] = s
        known = labels >= 0 if warm and rounds == 1 else np.ones(n, dtype=bool)
        changed = _changed_points(new_labels[known], labels[known])
        converged = changed <= cfg.converged_fraction * n and (rounds > 1 or warm)
        segments, labels = new_segments, new_labels
        if converged:
            break
        seg_lines = np.array([ln for ln, _ in segments]).reshape(-1, 3)
        groups = [idx for _, idx in segments]
        anchors = np.flatnonzero(labels < 0)
    lines, line_labels = lines_from_segments(pts, segments, cfg)
    res = finish_fit(lines, line_labels, keys, previous, rounds, total_it, energy, cfg)
    res.state.segments = np.array([ln for ln, _ in segments]).reshape(-1, 3)
    res.state.segment_of_point = labels
    return res


def lines_from_segments(points: np.ndarray, segments,
                        cfg: LineFitConfig) -> tuple[list[PlantingLine], np.ndarray]:
    """Planting lines (ids unset) from straight pieces ``[(line, plant indices)]`` joined by
    :func:`chain_segments`, and the (N,) index of its line per plant (-1 = none)."""
    chains = chain_segments(points, segments, cfg)
    labels = np.full(len(points), -1, dtype=np.int64)
    for k, chain in enumerate(chains):
        for sidx in chain:
            labels[segments[sidx][1]] = k
    return [_chain_line(points, [segments[i] for i in chain]) for chain in chains], labels


def chain_segments(points: np.ndarray, segments, cfg: LineFitConfig) -> list[list[int]]:
    """Join straight pieces that continue one planting line (a long line that bends gently, or one
    line split between two labels): within ``match_angle_deg`` of each other, the next piece
    starting at most ``line_gap`` after the previous ends (or overlapping it), and their ends at
    most the line tolerance apart sideways (parallel neighbours are a row spacing apart).
    Returns groups of segment indices."""
    m = len(segments)
    if m == 0:
        return []
    lines = np.array([ln for ln, _ in segments])
    d = direction(lines)
    ang = angle_between(lines[:, None, :], lines[None, :, :])
    tol = cfg.coral.outlier_cost
    cands = []
    for i, j in np.argwhere(np.triu(ang < np.radians(cfg.match_angle_deg), k=1)):
        dij = d[i] if d[i] @ d[j] >= 0 else -d[i]
        nrm = np.array([-dij[1], dij[0]])
        ti, tj = points[segments[i][1]] @ dij, points[segments[j][1]] @ dij
        a, b = (i, j) if ti.min() <= tj.min() else (j, i)
        ta, tb = (ti, tj) if a == i else (tj, ti)
        gap = tb.min() - ta.max()
        if gap > cfg.line_gap:
            continue
        # the two fitted lines, sideways, in the middle of the junction (of the overlap, if any)
        t_mid = 0.5 * (ta.max() + tb.min())
        side = abs(_lateral(lines[a], dij, nrm, t_mid) - _lateral(lines[b], dij, nrm, t_mid))
        if side <= tol:
            cands.append((float(np.hypot(max(gap, 0.0), side)), int(a), int(b)))
    parent = list(range(m))

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for _, a, b in cands:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[rb] = ra
    comps: dict[int, list[int]] = {}
    for k in range(m):
        comps.setdefault(root(k), []).append(k)
    return list(comps.values())


def _lateral(line: np.ndarray, d: np.ndarray, nrm: np.ndarray, t: float) -> float:
    """Coordinate along ``nrm`` of the point of ``line`` whose coordinate along ``d`` is ``t``."""
    denom = float(line[:2] @ nrm)
    return float((line[2] - t * (line[:2] @ d)) / (denom if abs(denom) > 1e-9 else 1e-9))


def _chain_line(points: np.ndarray, pieces) -> PlantingLine:
    """One planting line from straight pieces: TLS line of all its plants, polyline through the pieces."""
    idx = np.concatenate([i for _, i in pieces])
    line, _ = tls_fit(points[idx])
    d = direction(line[None])[0]
    t = points[idx] @ d
    srt = np.argsort(t)
    idx, t = idx[srt], t[srt]
    foot = line[:2] * line[2]
    verts = []
    for pl, pi in sorted(pieces, key=lambda p: float(np.mean(points[p[1]] @ d))):
        pd = direction(pl[None])[0]
        pf = pl[:2] * pl[2]
        tt = points[pi] @ pd
        ends = [pf + pd * tt.min(), pf + pd * tt.max()]
        verts.extend(sorted(ends, key=lambda e: float(e @ d)))
    rms = float(np.sqrt(np.mean((points[idx] @ line[:2] - line[2]) ** 2)))
    spacing = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return PlantingLine(id=-1, line=line, start=foot + d * t[0], end=foot + d * t[-1], plants=idx, rms=rms,
                        plant_spacing=spacing, vertices=np.array(verts))


def segments_from_labels(points: np.ndarray, labels: np.ndarray, n_labels: int,
                         cfg: LineFitConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """TLS line per label, without the plants farther than the line tolerance from it, split where
    consecutive plants are more than ``line_gap`` apart; pieces with fewer than ``min_line_plants``
    plants are dropped.

    Returns ``[(line, plant indices ordered along it)]``."""
    out = []
    order = np.argsort(labels, kind="stable")
    sl = labels[order]
    starts = np.searchsorted(sl, np.arange(n_labels))
    ends = np.searchsorted(sl, np.arange(n_labels), side="right")
    for a, b in zip(starts, ends, strict=True):
        if b - a < cfg.min_line_plants:
            continue
        idx = order[a:b]
        line, _ = tls_fit(points[idx])
        # A plant is on a planting line only within the line tolerance of its axis (the smoothness
        # term may pull a stray point next to a line into its label).
        idx = idx[np.abs(points[idx] @ line[:2] - line[2]) <= cfg.coral.outlier_cost]
        if len(idx) < cfg.min_line_plants:
            continue
        line, _ = tls_fit(points[idx])
        t = points[idx] @ direction(line[None])[0]
        srt = np.argsort(t)
        idx, t = idx[srt], t[srt]
        cuts = np.flatnonzero(np.diff(t) > cfg.line_gap) + 1
        for piece in np.split(idx, cuts):
            if len(piece) >= cfg.min_line_plants:
                out.append((tls_fit(points[piece])[0] if len(cuts) else line, piece))
    return out


def _initial_primal(problem, labels: np.ndarray) -> np.ndarray:
    """One-hot primal on each point's previous label when it is among its candidates, else nearest."""
    n, s = problem.shape
    u = np.zeros((n, s))
    hit = problem.slot_label == labels[:, None]
    hit &= labels[:, None] >= 0
    has = hit.any(axis=1)
    nearest = np.argmin(np.where(problem.valid, problem.costs, np.inf), axis=1)
    u[np.arange(n), np.where(has, np.argmax(hit, axis=1), nearest)] = 1.0
    return u


def _changed_points(a: np.ndarray, b: np.ndarray) -> int:
    """Points whose grouping differs between two labelings (label values may differ): each label of
    ``a`` is matched to the label of ``b`` it shares most points with."""
    if len(a) == 0:
        return 0
    pairs, count = np.unique(np.column_stack([a, b]), axis=0, return_counts=True)
    best: dict[int, int] = {}
    for (la, _), c in zip(pairs, count, strict=True):
        best[int(la)] = max(best.get(int(la), 0), int(c))
    return int(len(a) - sum(best.values()))


def match_lines(new: list[PlantingLine], old: list[PlantingLine], angle_tol: float,
                offset_tol: float) -> dict[int, int]:
    """Greedy one-to-one matching of new lines to old ones by overlap length along the direction,
    among pairs within ``angle_tol`` (rad) whose midpoints lie within ``offset_tol`` of the other line.
    Returns ``{new index: old index}``."""
    if not new or not old:
        return {}
    ln = np.array([a.line for a in new])
    lo = np.array([b.line for b in old])
    mn = np.array([a.midpoint for a in new])
    mo = np.array([b.midpoint for b in old])
    ang = angle_between(ln[:, None, :], lo[None, :, :])
    off_a = np.abs(mn @ lo[:, :2].T - lo[:, 2][None, :])
    off_b = np.abs(mo @ ln[:, :2].T - ln[:, 2][None, :]).T
    d = direction(ln)
    ts = np.stack([np.einsum("ij,ij->i", np.array([a.start for a in new]), d),
                   np.einsum("ij,ij->i", np.array([a.end for a in new]), d)], axis=1)
    t_old_s = np.array([b.start for b in old]) @ d.T
    t_old_e = np.array([b.end for b in old]) @ d.T
    lo_new, hi_new = ts.min(axis=1)[:, None], ts.max(axis=1)[:, None]
    lo_old, hi_old = np.minimum(t_old_s, t_old_e).T, np.maximum(t_old_s, t_old_e).T
    overlap = np.minimum(hi_new, hi_old) - np.maximum(lo_new, lo_old)
    ok = (ang < angle_tol) & (off_a < offset_tol) & (off_b < offset_tol) & (overlap > 0)
    pairs = np.argwhere(ok)
    if not len(pairs):
        return {}
    pairs = pairs[np.argsort(-overlap[ok], kind="stable")]
    out: dict[int, int] = {}
    used: set[int] = set()
    for a, b in pairs:
        if a not in out and b not in used:
            out[int(a)] = int(b)
            used.add(int(b))
    return out


def finish_fit(lines, labels, keys, previous, rounds, iterations, energy, cfg) -> LineFitResult:
    """The result of a line fit: line ids matched to ``previous`` lines (new ids from its next_id)."""
    old = previous.lines if previous is not None else []
    next_id = previous.next_id if previous is not None else 0
    match = match_lines(lines, old, np.radians(cfg.match_angle_deg), cfg.coral.outlier_cost * 2)
    for i, ln in enumerate(lines):
        if i in match:
            ln.id = old[match[i]].id
        else:
            ln.id = next_id
            next_id += 1
    ids = np.array([ln.id for ln in lines], dtype=np.int64)
    line_of_point = np.where(labels >= 0, ids[np.maximum(labels, 0)] if len(ids) else -1, -1)
    state = LineFitState(lines=lines, point_keys=np.asarray(keys), line_of_point=line_of_point,
                         next_id=next_id, segments=np.zeros((0, 3)),
                         segment_of_point=np.full(len(keys), -1, dtype=np.int64))
    return LineFitResult(lines=lines, labels=labels, state=state, rounds=rounds, iterations=iterations,
                         energy=energy)
