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
    explore_fraction: float = 0.02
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
    line_gap: float = 5.0
    """Largest gap between consecutive plants inside one planting line."""
    min_line_plants: int = 4
    duplicate_angle_deg: float = 1.0
    """Hypotheses closer than this angle and a third of ``coral.outlier_cost`` are duplicates."""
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
        return _result([], np.full(n, -1), keys, previous, 0, 0, 0.0, cfg)
    tree = cKDTree(pts)
    spacing = max(float(np.median(tree.query(pts, k=2)[0][:, 1])), 1e-3)
    graph = knn_graph(pts, cc.neighbours)

    # Round-0 hypotheses and initial labels.
    prev_lines = previous.lines if previous is not None else []
    labels = np.full(n, -1, dtype=np.int64)
    if prev_lines:
        seg_lines = np.array([ln.line for ln in prev_lines])
        seg_mid = np.array([ln.midpoint for ln in prev_lines])
        id_to_idx = {ln.id: i for i, ln in enumerate(prev_lines)}
        order = np.argsort(previous.point_keys)
        pos = np.searchsorted(previous.point_keys, keys, sorter=order)
        pos = np.clip(pos, 0, len(order) - 1)
        found = previous.point_keys[order[pos]] == keys if len(order) else np.zeros(n, bool)
        prev_id = np.where(found, previous.line_of_point[order[pos]] if len(order) else -1, -1)
        labels = np.array([id_to_idx.get(int(i), -1) for i in prev_id], dtype=np.int64)
        d_prev = distances(pts, seg_lines).min(axis=1)
        unexplained = np.flatnonzero((labels < 0) & (d_prev > cc.outlier_cost))
        explore = rng.choice(n, size=int(np.ceil(cfg.explore_fraction * n)), replace=False)
        anchors = np.union1d(unexplained, explore)
    else:
        seg_lines, seg_mid = np.zeros((0, 3)), np.zeros((0, 2))
        n_h = max(int(np.ceil(cfg.hypotheses_per_plant * n)), 1)
        anchors = rng.choice(n, size=min(n_h, n), replace=False)
    groups = [np.flatnonzero(labels == i) for i in range(len(seg_lines))]

    total_it, energy, rounds = 0, 0.0, 0
    segments: list[tuple[np.ndarray, np.ndarray]] = []
    for rounds in range(1, cfg.max_rounds + 1):
        h_lines, h_mid = sample_nearby_pairs(pts, anchors, rng, cfg.pair_neighbours, tree)
        r_lines, r_mid = sample_within_groups(pts, groups, cfg.resample_per_line, rng)
        new_lines, new_mid, new_cnt = refine_by_consensus(
            pts, np.vstack([r_lines, h_lines]), np.vstack([r_mid, h_mid]), cc.outlier_cost,
            cfg.refine_window * spacing, cfg.refine_iterations, cfg.min_line_plants)
        hyp = np.vstack([seg_lines, new_lines])
        mid = np.vstack([seg_mid, new_mid])
        score = np.r_[np.full(len(seg_lines), n + 1.0), new_cnt]
        keep = suppress_duplicates(hyp, mid, score, np.radians(cfg.duplicate_angle_deg), cc.outlier_cost / 3)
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
        converged = _same_partition(new_labels, labels) and (rounds > 1 or bool(prev_lines))
        segments, labels = new_segments, new_labels
        if converged:
            break
        seg_lines = np.array([ln for ln, _ in segments]).reshape(-1, 3)
        seg_mid = np.array([pts[idx].mean(axis=0) for _, idx in segments]).reshape(-1, 2)
        groups = [idx for _, idx in segments]
        anchors = np.flatnonzero(labels < 0)
    return _result(_build_lines(pts, segments), labels, keys, previous, rounds, total_it, energy, cfg)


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


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two labelings group the points identically (label values may differ)."""
    if a.shape != b.shape:
        return False
    pairs = np.unique(np.column_stack([a, b]), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b)) and bool(np.all((a < 0) == (b < 0)))


def _build_lines(points: np.ndarray, segments) -> list[PlantingLine]:
    lines = []
    for line, idx in segments:
        d = direction(line[None])[0]
        t = points[idx] @ d
        foot = line[:2] * line[2]
        rms = float(np.sqrt(np.mean((points[idx] @ line[:2] - line[2]) ** 2)))
        spacing = float(np.median(np.diff(np.sort(t)))) if len(t) > 1 else 0.0
        lines.append(PlantingLine(id=-1, line=line, start=foot + d * t.min(), end=foot + d * t.max(),
                                  plants=idx, rms=rms, plant_spacing=spacing))
    return lines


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


def _result(lines, labels, keys, previous, rounds, iterations, energy, cfg) -> LineFitResult:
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
                         next_id=next_id)
    return LineFitResult(lines=lines, labels=labels, state=state, rounds=rounds, iterations=iterations,
                         energy=energy)
