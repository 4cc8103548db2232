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

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.cluster.hierarchy import DisjointSet
from scipy.spatial import cKDTree
from scipy.special import fdtri
from scipy.stats import poisson

from .alleys import cut_at_alleys, shared_stretch, side_levels
from .coral import CoralConfig, build_problem, knn_graph, round_outliers, solve
from .geometry import (
    angle_between,
    as_points2d,
    canonical,
    direction,
    lateral,
    line_direction,
    local_distances,
    local_inliers,
    median,
    planting_line_distances,
    segment_distances,
    support_extents,
    support_midpoints,
    tls_fit,
    tls_lines,
)
from .hypotheses import (
    parallel_through,
    refine_by_consensus,
    sample_nearby_pairs,
    sample_within_groups,
    suppress_duplicates,
)
from .scale import LineScale, bounded_tolerance, estimate_scale, neighbour_line_spacing, truncated_sigma


@dataclass
class LineFitConfig:
    """Parameters of the line-fitting loop (lengths in metres, angles in degrees).

    The scale is measured from the data (:mod:`osiris_ros.reasoning.scale`): the line tolerance is
    ``tolerance_sigmas`` times the plants' scatter about their lines, and CORAL's outlier cost,
    lambda and beta are set from it (``lam`` and ``beta`` are in units of that tolerance: a line pays
    for itself when it explains ``beta`` plants that would otherwise be clutter)."""

    coral: CoralConfig = field(default_factory=CoralConfig)
    """Solver settings (neighbours, candidates, gate, iterations); its lam, beta and outlier_cost are
    set per call from ``lam``, ``beta`` and the measured tolerance."""
    lam: float = 0.4
    """CORAL smoothness weight lambda, in units of the line tolerance."""
    beta: float = 3.3
    """CORAL label cost beta, in units of the line tolerance."""
    tolerance: float = 0.0
    """Fixed line tolerance (m); 0 = measured from the data."""
    tolerance_sigmas: float = 3.0
    """Line tolerance in standard deviations of the measured scatter."""
    tolerance_min: float = 0.1
    """Smallest line tolerance (m), for near-perfect maps."""
    row_spacing_min: float = 0.5
    """Smallest distance between neighbouring planting lines (bounds the tolerance)."""
    row_spacing_max: float = 4.0
    """Largest distance between the two lines of a row (neighbours beyond it do not share gaps)."""
    hypotheses_per_plant: float = 0.3
    """Cold start: number of sampled hypotheses per plant."""
    explore_fraction: float = 0.005
    """Warm start: fraction of plants used as anchors of fresh hypotheses anyway."""
    pair_neighbours: int = 3
    """A hypothesis joins a plant to one of its ``pair_neighbours`` nearest plants."""
    resample_fraction: float = 0.1
    """Later rounds: at most this fraction of the plants (the unexplained ones) anchor fresh hypotheses."""
    resample_per_line: int = 2
    """Wide-baseline hypotheses re-sampled inside each current line per round."""
    refine_iterations: int = 6
    """Consensus refits of each sampled hypothesis before CORAL (local optimisation)."""
    refine_window: float = 3.0
    """Initial consensus window radius, in median plant spacings (doubles every refit)."""
    max_rounds: int = 6
    converged_fraction: float = 0.002
    """The loop stops when fewer than this fraction of the plants change line between rounds."""
    block_hops: int = 2
    """Warm start: the free block is the new plants grown by this many kNN-graph steps."""
    warm_changed_fraction: float = 0.05
    """A warm start stops after its first round when fewer than this fraction of the known plants
    changed piece (the previous solution still explains the plants)."""
    gap_spacings: float = 5.0
    """A gap longer than this many in-row spacings ends a straight piece; gaps between pieces of one
    line are bridged unless the neighbouring lines share the gap (an alley across the rows)."""
    line_gap: float = 5.0
    """Largest gap bridged inside a planting line that has no neighbouring lines to compare with."""
    line_gap_max: float = 30.0
    """Largest gap ever bridged inside one planting line."""
    min_line_plants: int = 4
    sparse_spacings: float = 3.0
    """A short line whose plants are this many in-row spacings apart (median step) or more is a chance
    alignment of clutter, not a planting line."""
    duplicate_shared: float = 0.5
    """A hypothesis sharing more than this fraction of its inliers with a better one is dropped."""
    match_angle_deg: float = 5.0
    """Parallel tolerance: line-id matching across calls and the least angle tolerance of chaining."""
    seed: int = 0

    def scaled_coral(self, tolerance: float) -> CoralConfig:
        """The relaxation's parameters in metres for line tolerance ``tolerance``."""
        return replace(self.coral, outlier_cost=tolerance, lam=self.lam * tolerance,
                       beta=self.beta * tolerance)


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
        return line_direction(self.line)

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
    scale: LineScale | None = None
    """Scale measured on the last solution (the next call starts from it)."""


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
    if n < max(cfg.min_line_plants, 2):
        return finish_fit([], np.full(n, -1), keys, previous, 0, 0, 0.0, cfg)
    tree = cKDTree(pts)  # one tree for the scale, the spacing, the kNN graph and the samples
    scale = call_scale(pts, cfg, previous, rng, tree)
    cc = cfg.scaled_coral(scale.tolerance)
    graph = knn_graph(pts, cc.neighbours, tree)
    spacing = max(graph.nearest, 1e-3)  # median nearest-neighbour distance

    # Hypotheses are straight segments: their support (the span of their plants) grows by at most
    # ``margin`` per round, so that a straight piece of a bending row claims only where it fits.
    margin = cfg.gap_spacings * spacing
    # first consensus refits: twice the tolerance, but never a third of the way to the next line
    coarse = min(2.0 * cc.outlier_cost,
                 0.3 * (scale.line_spacing if scale.line_spacing > 0 else cfg.row_spacing_min * 2.0))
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
        groups = [np.flatnonzero(labels == i) for i in range(len(seg_lines))]
        seg_ext = support_extents(pts, seg_lines, groups)
        new_pts = np.flatnonzero(~found)
        d_prev = local_distances(pts[new_pts], seg_lines, seg_ext, margin).min(axis=1)
        unexplained = new_pts[d_prev > cc.outlier_cost]
        explore = rng.choice(n, size=int(np.ceil(cfg.explore_fraction * n)), replace=False)
        anchors = np.union1d(unexplained, explore)
    else:
        seg_lines = np.zeros((0, 3))
        n_h = max(int(np.ceil(cfg.hypotheses_per_plant * n)), 1)
        anchors = rng.choice(n, size=min(n_h, n), replace=False)
        groups, seg_ext = [], np.zeros((0, 2))
    sticky = labels >= 0  # plants on a line in the previous call keep it within a wider gate
    # Convergence is judged on the planting lines (the chained pieces), not on the pieces: pieces of
    # one line trade plants between rounds without changing any line.
    line_labels = np.full(n, -1, dtype=np.int64)
    if warm:
        line_labels = np.where(found, previous.line_of_point[order[pos]] if len(order) else -1, -1)
    lines: list[PlantingLine] = []

    total_it, energy, rounds = 0, 0.0, 0
    released = False  # the last round converged but for pieces dropped whole, released for one more
    segments: list[tuple[np.ndarray, np.ndarray]] = []
    pool = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))  # hypotheses carried to the next round
    for rounds in range(1, cfg.max_rounds + 1):
        h_lines, h_mid = sample_nearby_pairs(pts, anchors, rng, cfg.pair_neighbours, tree)
        # through the anchors on no piece: a line still to find beside the found ones
        p_lines, p_mid = parallel_through(pts, anchors[labels[anchors] < 0], seg_lines, seg_ext, margin,
                                          1.5 * cfg.row_spacing_max, _room(scale, cfg))
        # Lines carried over from the previous call are already refined: re-sample them only
        # after a round that changed the solution.
        per_line = 0 if warm and rounds == 1 else cfg.resample_per_line
        # wide baselines inside the current pieces and inside the planting lines they chain into (a
        # hypothesis along a whole line can replace the pieces a noisy row was cut into)
        r_seg = sample_within_groups(pts, groups, per_line, rng)
        r_line = sample_within_groups(pts, [ln.plants for ln in lines], per_line, rng)
        refine = dict(band=cc.outlier_cost, window=cfg.refine_window * spacing,
                      iterations=cfg.refine_iterations, coarse_band=coarse)
        new_lines, _, new_cnt, new_ext = refine_by_consensus(
            pts, np.vstack([r_seg[0], r_line[0], h_lines]), np.vstack([r_seg[1], r_line[1], h_mid]),
            min_inliers=cfg.min_line_plants, **refine)
        par_lines, par_cnt, par_ext = _refine_parallel(pts, p_lines, p_mid, refine, lines, scale, cfg)
        new_lines = np.vstack([pool[0], new_lines, par_lines])
        new_ext = np.vstack([pool[1], new_ext, par_ext])
        new_cnt = np.r_[pool[2], new_cnt, par_cnt]
        hyp = np.vstack([seg_lines, new_lines])
        ext = np.vstack([seg_ext, new_ext])
        if warm and rounds == 1:  # the previous call's lines are kept (warm start, stable ids)
            seg_score = np.full(len(seg_lines), n + 1.0)
        else:  # a longer hypothesis through a current piece and its unexplained plants may replace it
            seg_score = np.sum(local_inliers(pts, seg_lines, seg_ext, 0.0, cc.outlier_cost), axis=0) + 0.5
        score = np.r_[seg_score, new_cnt]
        # hypotheses across the block of the lines found so far, or drifting from one of its lines to
        # the next, do not compete for their plants, nor suppress the hypotheses that share their inliers
        cand = np.flatnonzero(~_across_block(hyp, ext, score, lines, scale, cfg)
                              & ~_drifting_hypotheses(pts, hyp, ext, lines, cfg, scale))
        keep = cand[suppress_duplicates(pts, hyp[cand], score[cand], cc.outlier_cost, cfg.duplicate_shared,
                                        ext[cand], 0.0)]
        # in the order of their supports' midpoints, not of their sampling: the labels, and every
        # greedy step after them, then do not depend on the order the hypotheses were drawn in
        keep = keep[np.lexsort(support_midpoints(hyp[keep], ext[keep]).T[::-1])]
        remap = np.full(len(hyp), -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        fresh = keep >= len(seg_lines)
        hyp, ext = hyp[keep], ext[keep]
        lab0 = _remapped(labels, remap)
        beta_h = _slot_beta(pts, hyp, ext, lines, scale, cfg)
        block = None
        if warm and rounds == 1:
            # hysteresis: a line of the previous call keeps its label at KEEP_BETA of the cost a new
            # line pays, so that a line near the break-even (a sparse far line) does not come and go
            # as its plants are merged, split or nudged from one keyframe to the next
            beta_h = beta_h * np.where(fresh, 1.0, KEEP_BETA)
            block = _warm_block(pts, hyp, ext, margin, lab0, ~found | ((labels >= 0) & (lab0 < 0)),
                                fresh, graph, cc.outlier_cost, cfg.block_hops)
        if block is None:
            problem = build_problem(pts, hyp, cc, graph, ext, margin, beta=cc.beta * beta_h)
            sol = solve(problem, cc, u0=_initial_primal(problem, lab0))
            sol_labels = round_outliers(problem, sol, cfg.min_line_plants)
        else:  # block-coordinate step: only the plants around what is new are free
            sub, free, beta_l, sub_graph = block
            problem = build_problem(pts[sub], hyp, cc, sub_graph, ext, margin, beta=cc.beta * beta_l * beta_h,
                                    fixed=~free)
            sol = solve(problem, cc, u0=_initial_primal(problem, lab0[sub], held=~free))
            sol_labels = lab0.copy()
            sol_labels[sub[free]] = round_outliers(problem, sol, cfg.min_line_plants)[free]
        total_it += sol.iterations
        energy = sol.energy
        new_segments = segments_from_labels(pts, sol_labels, len(hyp), cfg, scale)
        new_labels = _member_labels(n, [idx for _, idx in new_segments])
        new_lines, new_line_labels = lines_from_segments(pts, new_segments, cfg, scale, sticky)
        known = labels >= 0 if warm and rounds == 1 else np.ones(n, dtype=bool)
        changed = _changed_points(new_line_labels[known], line_labels[known])
        # a warm start keeps the previous solution unless the new plants changed it a lot
        frac = cfg.warm_changed_fraction if warm and rounds == 1 else cfg.converged_fraction
        converged = changed <= frac * max(int(known.sum()), 1) and (rounds > 1 or warm)
        segments, labels = new_segments, new_labels
        lines, line_labels = new_lines, new_line_labels
        # a piece the post-processing dropped whole (a line tilted by a few plants' scatter, free in
        # a slot of its block) would be carried unchanged into every round, and the rounds would
        # converge without the line: it goes, its plants unexplained and sampled again, and a round
        # that converged with such pieces gets one more
        dropped = {s for s, (_, idx) in enumerate(segments)
                   if len(idx) >= cfg.min_line_plants and np.all(line_labels[idx] < 0)}
        if converged and (not dropped or released or rounds == cfg.max_rounds):
            break
        released = converged
        if dropped:
            segments = [sg for s, sg in enumerate(segments) if s not in dropped]
            labels = _member_labels(n, [idx for _, idx in segments])
        seg_lines = np.array([ln for ln, _ in segments]).reshape(-1, 3)
        groups = [idx for _, idx in segments]
        seg_ext = support_extents(pts, seg_lines, groups)
        pool = _slot_pool(pts, hyp[fresh], ext[fresh], labels, lines, scale, cfg)
        anchors = np.flatnonzero(labels < 0)
        cap = max(int(np.ceil(cfg.resample_fraction * n)), 20)
        priority = rng.random(n)  # one draw per plant: the subsample below keeps its other anchors
        if len(anchors) > cap:  # unexplained plants are mostly clutter once the lines are found
            anchors = np.sort(anchors[np.argsort(priority[anchors], kind="stable")[:cap]])
    res = finish_fit(lines, line_labels, keys, previous, rounds, total_it, energy, cfg, scale)
    res.state.segments = np.array([ln for ln, _ in segments]).reshape(-1, 3)
    res.state.segment_of_point = labels
    if cfg.tolerance <= 0:
        res.state.scale = measure_scale(pts, segments, scale, cfg, lines)
    return res


def _refine_parallel(points: np.ndarray, hyp: np.ndarray, anchors: np.ndarray, refine: dict,
                     lines: list[PlantingLine], scale: LineScale, cfg: LineFitConfig,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The consensus refits (lines, inlier counts, supports) of the hypotheses ``hyp`` parallel to
    the found ``lines`` (:func:`parallel_through`): each refit free, and where that refit turned it
    by more than the parallel tolerance from its block's direction, or kept too few plants, refit
    along that direction too (:func:`refine_by_consensus` ``fixed``) when it then lies in an empty
    slot of the block (:func:`_slot_beta`). The direction of a block comes from all its lines'
    plants; a free refit of a sparse line's few plants, scattered about it, and the clutter beside
    them tilts it out of its slot (the demo's block-edge line, 8 plants over 14 m: 10 degrees),
    where a dense line's refit stays parallel by itself."""
    free = refine_by_consensus(points, hyp, anchors, min_inliers=0, **refine)
    ok = free[2] >= cfg.min_line_plants
    turned = np.flatnonzero(~ok | (angle_between(free[0], hyp) > np.radians(cfg.match_angle_deg)))
    # each hypothesis is refit on its own, so only the turned ones need the direction-held refit
    held = refine_by_consensus(points, hyp[turned], anchors[turned], min_inliers=cfg.min_line_plants,
                               fixed=True, **refine)
    also = _slot_beta(points, held[0], held[3], lines, scale, cfg) == 0.0
    return (np.vstack([free[0][ok], held[0][also]]), np.r_[free[2][ok], held[2][also]],
            np.vstack([free[3][ok], held[3][also]]))


def _member_labels(n: int, groups: list[np.ndarray]) -> np.ndarray:
    """(n,) index of its group per plant (-1 = none) for groups of plant indices (a round's pieces,
    the planting lines)."""
    labels = np.full(n, -1, dtype=np.int64)
    for k, idx in enumerate(groups):
        labels[idx] = k
    return labels


def _slot_pool(points: np.ndarray, hyp: np.ndarray, ext: np.ndarray, labels: np.ndarray,
               lines: list[PlantingLine], scale: LineScale, cfg: LineFitConfig,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fresh hypotheses of a round (lines, supports, unexplained inlier counts) that the round
    left unexplained (at least ``min_line_plants`` inliers on no line) and that lie in a slot the
    lines found in it predict (:func:`_slot_beta`): they compete again in the next round. The next
    round samples only from the unexplained plants, and pairs of a sparse line's few plants,
    scattered about it, tilt and drift to the next line in their consensus refit, so a sparse line a
    round's random samples found before any block was there to predict it (the first round) would
    otherwise not be proposed again (the demo's farthest line: 5 plants at the block's edge)."""
    empty = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))
    if not len(hyp):
        return empty
    inl = local_inliers(points, hyp, ext, 0.0, scale.tolerance)
    free = np.sum(inl & (labels < 0)[:, None], axis=0)
    keep = np.flatnonzero(free >= cfg.min_line_plants)
    if not keep.size:
        return empty
    keep = keep[_slot_beta(points, hyp[keep], ext[keep], lines, scale, cfg) == 0.0]
    return hyp[keep], ext[keep], free[keep].astype(np.float64)


KEEP_BETA = 0.5
"""Share of the label cost a line carried over from the previous call pays to stay (warm start), and
a line found in a slot of its block pays in the rounds after (:func:`_slot_beta`)."""


def _across_block(hyp: np.ndarray, ext: np.ndarray, count: np.ndarray, lines: list[PlantingLine],
                  scale: LineScale, cfg: LineFitConfig) -> np.ndarray:
    """(H,) mask of the hypotheses (supports ``ext``, ``count`` inliers) that run across the block of
    the planting lines found so far.  The lines of a block are parallel: a hypothesis tilted from the
    plant-weighted direction of the found lines around its support's midpoint (within 1.5 x
    ``row_spacing_max`` of their extents; at least two lines, within 15 deg of that direction) by
    more than twice the parallel tolerance (the turn allowed where two pieces of a bending line
    meet) and 3 standard deviations of its own direction (``sigma / sqrt(S_tt)``, its inliers spread
    evenly over its support) takes a few plants of each line it crosses, and the clutter between
    them, from the hypotheses along those lines -- in the relaxation such a hypothesis is cheap (one
    label cost for the plants of two sparse lines), and the post-processing releases the line it
    makes (:func:`_crossing_lines`, :func:`_drop_stray_lines`), leaving those plants on no line."""
    out = np.zeros(len(hyp), dtype=bool)
    if len(lines) < 2 or not len(hyp):
        return out
    arr = np.array([ln.line for ln in lines])
    size = np.array([len(ln.plants) for ln in lines], dtype=float)
    near = segment_distances(support_midpoints(hyp, ext), np.array([ln.start for ln in lines]),
                              np.array([ln.end for ln in lines])) <= 1.5 * cfg.row_spacing_max
    nrm = _block_normals(arr, near * size[None])
    spread = angle_between(nrm[:, None, :], arr[None, :, :])
    agree = (near.sum(axis=1) >= 2) & np.all(~near | (spread <= np.radians(15.0)), axis=1)
    tilt = angle_between(nrm, hyp)
    length = np.maximum(ext[:, 1] - ext[:, 0], 1e-6)
    sd = max(scale.sigma, 1e-3) / np.sqrt(np.maximum(count, 2.0) * length ** 2 / 12.0)
    return agree & (tilt > np.maximum(2.0 * np.radians(cfg.match_angle_deg), 3.0 * sd))


def _block_normals(lines: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(H, 2) unit normals of the weighted mean direction of the ``lines`` (L, 3), one per row of
    ``weight`` (H, L): the direction of the block around each of H places (doubled angles: lines are
    undirected)."""
    dirs = direction(lines)
    ang2 = 2.0 * np.arctan2(dirs[:, 1], dirs[:, 0])
    block = 0.5 * np.arctan2(weight @ np.sin(ang2), weight @ np.cos(ang2))
    return np.column_stack([-np.sin(block), np.cos(block)])


SLOT_STEP_SPACINGS = 2.0
"""A hypothesis in an empty slot of the block is a planting line there when the median step between
its plants is at most this many in-row spacings (at most every other plant missing); a chance
alignment of clutter in a lane or between two blocks is sparser."""
EDGE_SLOT_SPACINGS = 1.25
"""Beyond the outermost line of a block, the slot its regular spacing predicts: at most this many
measured line spacings from that line (and at least :func:`_room`), nothing on the other side within
reach (:func:`_slot_beta`)."""
EDGE_SLOT_P = 0.01
"""A hypothesis in the slot beyond the block's edge is free only where its plants stand out of the
ground beside them (:func:`_scan_p` below this): the block predicts a line there, but clutter along a
long edge aligns by chance somewhere (a weaker test than :data:`STANDS_OUT_P`, which alone must tell
a sparse line from clutter)."""


def _slot_beta(points: np.ndarray, hyp: np.ndarray, ext: np.ndarray, lines: list[PlantingLine],
               scale: LineScale, cfg: LineFitConfig) -> np.ndarray:
    """(H,) factor of the label cost of each hypothesis (supports ``ext``): 0 for a hypothesis in an
    empty slot of the block of the lines found so far, else 1.  The planting lines of a block are
    parallel and evenly spaced, so where the found lines leave a slot that holds another line (the
    nearest found line on each side at least :func:`_room` away and at most 1.5 x
    ``row_spacing_max``, at the support's midpoint and at both its ends, beside the line's extent
    and parallel to it), the block already predicts a line; a line there whose plants follow one
    another at the in-row spacing (median step at most ``SLOT_STEP_SPACINGS`` in-row spacings, at
    least ``min_line_plants`` within the tolerance) is not charged the cost of a new line.  A short,
    sparse line between two such lines is otherwise not paid for: its plants' kNN edges to the
    clutter and to the line beside it cost smoothness, which they do not as outliers (Riseholme:
    two neighbouring lines of 7-8 vines left out).  The slot just beyond the block's outermost line
    (one line spacing out, :data:`EDGE_SLOT_SPACINGS`, nothing further out within reach) is
    predicted too (the demo's farthest line: 5 plants seen 6-7 m away); a hypothesis on a found
    line is judged by the lines beside it, so a line found in an edge slot stays free in the next
    round, and one inside the block pays ``KEEP_BETA`` of the cost (the warm start's hysteresis).
    Paying it in full, a sparse line found in an empty slot was dropped in the next round, found
    again in the one after, and was out or in wherever the rounds stopped (Riseholme, hard case:
    lines of 6-9 vines; 4 runs of 18 with a section split at the missing line)."""
    out = np.ones(len(hyp))
    if len(lines) < 2 or not len(hyp):
        return out
    room = _room(scale, cfg)
    reach = 1.5 * cfg.row_spacing_max
    along = cfg.gap_spacings * scale.spacing
    min_ang = np.radians(cfg.match_angle_deg)
    dh = direction(hyp)
    foot = hyp[:, :2] * hyp[:, 2:3]
    slot = np.arange(len(hyp))
    on_line = np.zeros(len(hyp), dtype=bool)  # lies on a found line (it is that line)
    at_edge = np.zeros(len(hyp), dtype=bool)  # in the slot beyond the block's edge
    for at in (ext.mean(axis=1), ext[:, 0], ext[:, 1]):  # the midpoint first: it rules out most
        p = foot[slot] + dh[slot] * at[slot, None]
        pos = np.full(len(slot), np.inf)
        neg = np.full(len(slot), np.inf)
        for ln in lines:
            dj = ln.direction
            t = p @ dj
            lo, hi = sorted((float(ln.start @ dj), float(ln.end @ dj)))
            beside = np.flatnonzero((t >= lo - along) & (t <= hi + along)
                                    & (angle_between(hyp[slot], ln.line) <= min_ang))
            if not beside.size:
                continue
            side = (p[beside] @ ln.line[:2] - ln.line[2]) * np.sign(hyp[slot[beside], :2] @ ln.line[:2])
            dist = planting_line_distances(p[beside], ln)
            on = dist < 0.5 * room
            on_line[slot[beside]] |= on
            dist = np.where(on, np.inf, dist)  # its own line is not a neighbour
            pos[beside] = np.where(side < 0, np.minimum(pos[beside], dist), pos[beside])
            neg[beside] = np.where(side >= 0, np.minimum(neg[beside], dist), neg[beside])
        inner = (pos >= room) & (neg >= room) & (pos <= reach) & (neg <= reach)
        near, far = np.minimum(pos, neg), np.maximum(pos, neg)
        edge = (near >= room) & (near <= EDGE_SLOT_SPACINGS * scale.line_spacing) & (far > reach)
        at_edge[slot[edge & ~inner]] = True
        slot = slot[inner | edge]
        if not slot.size:
            return out
    inl = local_inliers(points, hyp[slot], ext[slot], 0.0, scale.tolerance)
    for k, h in enumerate(slot):
        t = np.sort(points[inl[:, k]] @ dh[h])
        if len(t) < cfg.min_line_plants or median(np.diff(t)) > SLOT_STEP_SPACINGS * scale.spacing:
            continue
        # beyond the edge no line on the far side bounds the slot: its plants must stand out too
        if not at_edge[h] or _scan_p(points, hyp[h], dh[h], t[0], t[-1], len(t), scale, cfg) < EDGE_SLOT_P:
            out[h] = KEEP_BETA if on_line[h] and not at_edge[h] else 0.0
    return out


def _room(scale: LineScale, cfg: LineFitConfig) -> float:
    """Least sideways distance from the found lines at which another planting line fits: 3/4 of the
    measured spacing between lines (of ``row_spacing_min`` when it is not measured)."""
    return 0.75 * (scale.line_spacing if scale.line_spacing > 0 else cfg.row_spacing_min)


def call_scale(points: np.ndarray, cfg: LineFitConfig, previous: LineFitState | None,
               rng: np.random.Generator, tree: cKDTree | None = None) -> LineScale:
    """The scale of this call: the one measured on the previous solution (warm start), else
    estimated from the plants (:func:`osiris_ros.reasoning.scale.estimate_scale`); a fixed
    ``cfg.tolerance`` overrides the measured tolerance."""
    if previous is not None and previous.scale is not None and len(previous.lines):
        scale = replace(previous.scale)
    else:
        scale = estimate_scale(points, rng, cfg.tolerance_sigmas, cfg.tolerance_min, cfg.row_spacing_max,
                               cfg.min_line_plants, tree=tree)
    if cfg.tolerance > 0:
        scale = replace(scale, tolerance=cfg.tolerance, sigma=cfg.tolerance / cfg.tolerance_sigmas,
                        curve_sigma=0.0, curve_tolerance=0.0)
    return scale


def measure_scale(points: np.ndarray, segments, scale: LineScale, cfg: LineFitConfig,
                  lines: list[PlantingLine] | None = None) -> LineScale:
    """The scale re-measured on fitted pieces: scatter of all plants within 1.6 x the tolerance of
    their nearest piece (along its support) (a band wider than the one that selected them), distance between
    neighbouring pieces; the scatter about the curves of the long planting ``lines`` (their plants,
    within the plant tolerance that selected them).  Falls back to ``scale`` with too few plants."""
    if not segments:
        return scale
    res_c = _curve_offsets(points, lines or [], cfg, scale)
    lines = np.array([ln for ln, _ in segments])
    band = 1.6 * scale.tolerance
    # distance to the nearest piece along its support (an infinite line of a slightly tilted piece
    # crosses the other lines of a long block and would pull the distances down)
    ext = support_extents(points, lines, [i for _, i in segments])
    d = local_distances(points, lines, ext, cfg.gap_spacings * scale.spacing).min(axis=1)
    if int(np.sum(d < band)) < 10:
        return scale
    sigma = truncated_sigma(d, band)
    ls = neighbour_line_spacing(points, lines, [i for _, i in segments], 4.0 * max(sigma, 0.02),
                                np.radians(cfg.match_angle_deg))
    ls = ls if ls > 0 else scale.line_spacing
    tol = bounded_tolerance(sigma, cfg.tolerance_sigmas, cfg.tolerance_min, ls, cfg.row_spacing_max)
    sigma_c, tol_c = scale.curve_sigma, min(scale.curve_tolerance, tol)
    if res_c.size >= 10 and scale.plant_tolerance > 0:
        sigma_c = truncated_sigma(res_c, scale.plant_tolerance * (1.0 + 1e-9))
        tol_c = min(bounded_tolerance(sigma_c, cfg.tolerance_sigmas, cfg.tolerance_min, ls,
                                      cfg.row_spacing_max), tol)
    return LineScale(sigma=sigma, tolerance=tol, spacing=scale.spacing, line_spacing=ls,
                     residuals=int(np.sum(d < band)), curve_sigma=sigma_c, curve_tolerance=tol_c)


def _curve_offsets(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig, scale: LineScale,
                   enough: int = 1000) -> np.ndarray:
    """Absolute offsets of the plants of the long lines (at least 3 x ``min_line_plants``) from their
    curves (:func:`line_curve`), the longest lines first until ``enough`` offsets; scaled by
    sqrt(m / (m - 3)) for the curve's three coefficients fitted to the m plants of its window."""
    out, n = [], 0
    half = CURVE_WINDOW_SPACINGS * scale.spacing
    for ln in sorted(lines, key=lambda x: -len(x.plants)):
        if len(ln.plants) < 3 * cfg.min_line_plants or n >= enough:
            break
        p = points[ln.plants]
        t, r = p @ ln.direction, p @ ln.line[:2] - ln.line[2]
        m = len(t) * min(1.0, 2.0 * half / max(float(np.ptp(t)), 1e-9))
        out.append(np.abs(r - line_curve(t, r, t, half)) * np.sqrt(m / max(m - 3.0, 1.0)))
        n += len(t)
    return np.concatenate(out) if out else np.zeros(0)


def lines_from_segments(points: np.ndarray, segments, cfg: LineFitConfig, scale: LineScale,
                        sticky: np.ndarray | None = None) -> tuple[list[PlantingLine], np.ndarray]:
    """Planting lines (ids unset) from straight pieces ``[(line, plant indices)]`` grown over free
    plants (:func:`grow_segments`; ``sticky`` plants, on a line in the previous call, within 1.5 x
    the tolerance), joined by :func:`chain_segments`, short stray lines dropped, and the (N,) index
    of its line per plant (-1 = none)."""
    segments = grow_segments(points, segments, cfg, scale, sticky)
    chains = chain_segments(points, segments, cfg, scale)
    lines = [_chain_line(points, [segments[i] for i in chain]) for chain in chains]
    for _ in range(4):  # a released piece lets a longer one grow, which may reach the next one
        released = _stray_pieces(points, segments, chains, cfg, scale)
        for c in _crossing_lines(points, lines, cfg, scale):
            released.update(chains[c])
        # a short line across the block that the drop below would remove: between a row's pieces it
        # keeps them apart (they chain with the mutually nearest piece), so it goes before the chaining
        for c in np.flatnonzero(_stray_line_verdicts(points, lines, cfg, scale)[2]):
            released.update(chains[c])
        if not released:
            break
        # the released pieces go; their plants are free for the others to grow over
        kept = [sg for k, sg in enumerate(segments) if k not in released]
        segments = grow_segments(points, kept, cfg, scale, sticky)
        chains = chain_segments(points, segments, cfg, scale)
        lines = [_chain_line(points, [segments[i] for i in chain]) for chain in chains]
    if _extend_over_gaps(points, segments, chains, cfg, scale):
        lines = [_chain_line(points, [segments[i] for i in chain]) for chain in chains]
    if _join_bends(points, lines, chains, cfg, scale):
        lines = [_chain_line(points, [segments[i] for i in chain]) for chain in chains]
    for _ in range(3):  # a line cut at an alley leaves it empty for the line beside it to see
        pieces = cut_at_alleys(points, segments, chains, lines, cfg, scale)
        if pieces is None:
            break
        lines = [_chain_line(points, chain) for chain in pieces]
        segments = [pc for chain in pieces for pc in chain]
        ends = np.cumsum([len(chain) for chain in pieces])
        chains = [list(range(e - len(chain), e)) for chain, e in zip(pieces, ends, strict=True)]
    lines = _drop_stray_lines(points, lines, cfg, scale)
    lines = _parallel_short_lines(points, lines, cfg, scale)
    lines = _curve_members(points, lines, cfg, scale)
    return lines, _member_labels(len(points), [ln.plants for ln in lines])


CHI2_3DOF_99 = 11.34
"""99 % quantile of the chi-square distribution with 3 degrees of freedom (a quadratic's coefficients)."""


def _join_bends(points: np.ndarray, lines: list[PlantingLine], chains: list[list[int]], cfg: LineFitConfig,
                scale: LineScale) -> bool:
    """Two planting lines that meet end to end (their ends at most ``gap_spacings`` in-row spacings
    apart along the first one, overlapping by at most two spacings, within 15 deg and half a line
    spacing sideways) are one bending line when one smooth curve explains their plants near the
    junction as well as two curves do: a local quadratic (the curve model of :func:`line_curve`, over
    ``CURVE_WINDOW_SPACINGS`` in-row spacings either side of the junction) through the plants of both
    raises the residual sum of squares by less than the 99 % chi-square quantile with 3 degrees of
    freedom (the second curve's coefficients), in units of the farm's ``sigma`` squared: a likelihood
    ratio test.  On a bending row at 0.25 m noise the straight pieces either side of a turn are
    tilted by their scatter beyond what the junction test of :func:`chain_segments` allows (a 7-plant
    piece at +5 deg and a 10-plant one at -5 deg 3 m apart on the vineyard profile's 40 m rows, which
    bend 1 m); two lines side by side do not fit one curve.  Joins the lowest ratio first, each end
    once; edits ``chains`` in place; True if any joined."""
    if len(lines) < 2:
        return False
    sig2 = max(scale.sigma, 1e-3) ** 2
    g_in = cfg.gap_spacings * scale.spacing
    side_max = 0.5 * (scale.line_spacing if scale.line_spacing > 0 else cfg.row_spacing_max)
    window = CURVE_WINDOW_SPACINGS * scale.spacing
    arr = np.array([ln.line for ln in lines])
    ends = np.array([[ln.start, ln.end] for ln in lines])  # (L, 2 ends, 2)
    a, b = np.nonzero(np.triu(angle_between(arr[:, None, :], arr[None, :, :]) <= np.radians(15.0), k=1))
    # the two ends nearest each other, and a's direction towards its end ea
    dd = np.linalg.norm(ends[a][:, :, None, :] - ends[b][:, None, :, :], axis=3).reshape(len(a), 4)
    ea, eb = np.divmod(np.argmin(dd, axis=1), 2)
    d = direction(arr[a]) * np.where(ea == 1, 1.0, -1.0)[:, None]
    nrm = np.column_stack([-d[:, 1], d[:, 0]])
    pa_end, pb_end = ends[a, ea], ends[b, eb]
    t_a = np.einsum("ij,ij->i", pa_end, d)
    tb = np.einsum("ikj,ij->ik", ends[b], d)  # b's ends along d (its extreme plants, nearly)
    gap = tb.min(axis=1) - t_a
    ok = (gap >= -2.0 * scale.spacing - side_max) & (gap <= g_in + side_max)
    ok &= np.abs(np.einsum("ij,ij->i", pb_end - pa_end, nrm)) <= side_max
    size = np.array([len(ln.plants) for ln in lines])
    ok &= np.maximum(size[a], size[b]) >= 3 * cfg.min_line_plants  # one of them a long line
    cands = []
    for k in np.flatnonzero(ok):
        pa, pb = points[lines[a[k]].plants], points[lines[b[k]].plants]
        ta, tbk = pa @ d[k], pb @ d[k]
        gap_k = float(tbk.min() - t_a[k])
        if gap_k < -2.0 * scale.spacing or gap_k > g_in or tbk.max() <= t_a[k]:
            continue
        near_a = pa[ta >= t_a[k] - window]
        near_b = pb[tbk <= tbk.min() + window]
        lr = (_quad_rss(np.vstack([near_a, near_b])) - _quad_rss(near_a) - _quad_rss(near_b)) / sig2
        if lr <= CHI2_3DOF_99:
            cands.append((lr, int(a[k]), int(ea[k]), int(b[k]), int(eb[k])))
    if not cands:
        return False
    joins = DisjointSet(range(len(lines)))
    used: set[tuple[int, int]] = set()
    joined = False
    for _lr, i, ei, j, ej in sorted(cands):
        if (i, ei) in used or (j, ej) in used or joins.connected(i, j):
            continue
        used.update({(i, ei), (j, ej)})
        joins.merge(i, j)
        joined = True
    if joined:
        groups: dict[int, list[int]] = {}
        for k in range(len(lines)):
            groups.setdefault(joins[k], []).extend(chains[k])
        chains[:] = list(groups.values())
    return joined


def _quad_rss(p: np.ndarray) -> float:
    """Residual sum of squares of the least-squares quadratic offset r(t) of plants ``p`` in the frame
    of their TLS line (0 for fewer than 4 plants)."""
    if len(p) < 4:
        return 0.0
    return _parabola(p, tls_fit(p)[0])[3]


def _parabola(p: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Least-squares quadratic offset r(t) of plants ``p`` in the frame of ``line``: their coordinates
    ``t`` along it (centred) and offsets ``r`` from it, the coefficients ``(c0, c1, c2)`` and the
    residual sum of squares."""
    t = p @ line_direction(line)
    t = t - t.mean()
    r = p @ line[:2] - line[2]
    basis = np.column_stack([np.ones_like(t), t, t * t])
    coef, *_ = np.linalg.lstsq(basis, r, rcond=None)
    return t, r, coef, float(np.sum((r - basis @ coef) ** 2))


def _extend_over_gaps(points: np.ndarray, segments, chains: list[list[int]], cfg: LineFitConfig,
                      scale: LineScale) -> bool:
    """A line's first or last few plants beyond an unobserved stretch (fewer than
    ``min_line_plants``, so no piece of their own): a run of at least two free plants on the axis of
    the line's end piece (within the tolerance), its plants at most ``SLOT_STEP_SPACINGS`` in-row
    spacings apart, beyond a gap up to ``line_gap_max`` that the neighbouring lines bridge
    (:func:`_bridged`) and not within reach of another piece's axis, joins that end piece.  Edits
    ``segments`` in place; True if any joined."""
    if not segments:
        return False
    pcs = _pieces(points, segments)
    held = _held(len(points), pcs)
    taken = held.copy()
    lines = np.array([p.line for p in pcs])
    reach = cfg.gap_spacings * scale.spacing
    changed = False
    free = np.flatnonzero(~taken)
    p_free = points[free]
    for chain in chains:
        d0 = line_direction(lines[chain[0]])
        t_of = {k: points[segments[k][1]] @ d0 for k in chain}
        first = min(chain, key=lambda k: t_of[k].min())
        last = max(chain, key=lambda k: t_of[k].max())
        ends = [(first, -1.0), (last, 1.0)]
        for k, sgn in ends:
            ln, idx = segments[k]
            d_ln = line_direction(ln)
            d = d_ln * (sgn if d0 @ d_ln >= 0 else -sgn)
            nrm = np.array([-d[1], d[0]])
            t_end = float(np.max(points[idx] @ d))
            if not free.size:
                return changed
            t = p_free @ d - t_end
            on = np.abs(p_free @ ln[:2] - ln[2]) <= scale.tolerance
            on &= (t > reach) & (t <= cfg.line_gap_max)
            if on.sum() < 2:
                continue
            cand = free[on][np.argsort(t[on])]
            tc = np.sort(t[on])
            # consecutive plants of a line: steps of at most SLOT_STEP_SPACINGS in-row spacings (at
            # most every other plant missing; a chance pair of clutter plants on the axis is rarely
            # that close)
            run = cand[: 1 + int(np.argmax(np.r_[np.diff(tc) > SLOT_STEP_SPACINGS * scale.spacing, True]))]
            if len(run) < 2 or len(run) >= cfg.min_line_plants:
                continue
            # the first plants of another piece on the same axis (a line beyond an alley) stay its own
            others = np.array([j for j in range(len(segments)) if j != k])
            if others.size:
                ext_o = support_extents(points, lines[others], [segments[j][1] for j in others])
                if np.any(local_distances(points[run], lines[others], ext_o, reach) <= scale.tolerance):
                    continue
            if not _bridged(points, pcs, held, (k, k), lines, d, nrm, t_end, t_end + float(tc[0]), scale,
                            cfg):
                continue
            new = np.r_[idx, run]
            segments[k] = (ln, new[np.argsort(points[new] @ d_ln)])
            taken[run] = True
            free = np.flatnonzero(~taken)
            p_free = points[free]
            changed = True
    return changed


def _crossing_lines(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                    scale: LineScale) -> set[int]:
    """Planting lines do not cross one another and hold plants at the in-row spacing.  The lines
    that cross a line with more plants and as dense (their plants beyond the tolerance on both sides
    of it, within its extent, at more than the parallel tolerance), that run across most of the
    longer and as dense lines around them (more than 30 degrees: the lines of a block are parallel)
    or, short, whose plants are farther apart than ``sparse_spacings`` in-row spacings (median
    step): chance alignments of clutter and plants of several lines."""
    tol = scale.tolerance
    if not lines:
        return set()
    sizes = np.array([len(ln.plants) for ln in lines])
    arr = np.array([ln.line for ln in lines])
    dirs = direction(arr)
    step = np.array([ln.plant_spacing for ln in lines])
    ang = angle_between(arr[:, None, :], arr[None, :, :])
    sparse = (step > cfg.sparse_spacings * scale.spacing) & (sizes < 6 * cfg.min_line_plants)
    for k in np.flatnonzero(sparse):
        sparse[k] = not _stands_out(points, lines[k], scale, cfg)
    # [k, j]: line j is as dense as line k (only such a line outranks k)
    denser = step[None, :] <= 1.25 * step[:, None]
    # across the block: the lines around k (with more plants, as dense) run in another direction
    close = _around(lines, cfg)
    around = close & (sizes[None, :] > sizes[:, None]) & denser
    w = around * sizes[None, :]
    across = (around.sum(axis=1) >= 2) & (np.sum(w * (ang > np.radians(30.0)), axis=1) > 0.5 * w.sum(axis=1))
    # [k, j]: plants of k beyond the tolerance on both sides of j, within j's extent
    pts = points[np.concatenate([ln.plants for ln in lines])]
    first = np.r_[0, np.cumsum(sizes)[:-1]]
    t = pts @ dirs.T
    ends = np.stack([np.einsum("ij,ij->i", np.array([ln.start for ln in lines]), dirs),
                     np.einsum("ij,ij->i", np.array([ln.end for ln in lines]), dirs)], axis=1)
    inside = (t >= ends.min(axis=1)) & (t <= ends.max(axis=1))
    side = pts @ arr[:, :2].T - arr[:, 2]
    crosses = (np.add.reduceat((inside & (side > tol)).astype(np.int64), first, axis=0) > 0) & \
        (np.add.reduceat((inside & (side < -tol)).astype(np.int64), first, axis=0) > 0)
    # of two lines that cross, the one along the block around them is the planting line, whatever
    # their plants and density: a chance alignment of clutter across a sparse block holds a few
    # plants of each line it crosses, and the clutter between them, and can outnumber one of them
    off = _off_block(lines, cfg, scale)
    crosses &= (denser | (off[:, None] & ~off[None, :])) & (ang > np.radians(cfg.match_angle_deg))
    order = np.lexsort((-sizes, off))
    bad = np.zeros(len(lines), dtype=bool)
    for rank, k in enumerate(order):
        bad[k] = sparse[k] or across[k] or bool(np.any(crosses[k, order[:rank]] & ~bad[order[:rank]]))
    return {int(k) for k in np.flatnonzero(bad)}


def _off_block(lines: list[PlantingLine], cfg: LineFitConfig, scale: LineScale) -> np.ndarray:
    """(L,) mask of the lines that run across the block around them: tilted from the plant-weighted
    direction of the other lines within their length and twice ``row_spacing_max`` of their midpoint
    (at least two) by more than twice the parallel tolerance (the turn allowed where two pieces of a
    bending line meet) and 3 standard deviations of their own direction (``sigma / sqrt(S_tt)``, the
    plants spread evenly over the line)."""
    sizes = np.array([len(ln.plants) for ln in lines], dtype=float)
    arr = np.array([ln.line for ln in lines]).reshape(-1, 3)
    length = np.array([ln.length for ln in lines])
    others = _around(lines, cfg)
    np.fill_diagonal(others, False)
    tilt = angle_between(_block_normals(arr, others * sizes[None, :]), arr)
    sd = max(scale.sigma, 1e-3) / np.sqrt(np.maximum(sizes, 2.0) * np.maximum(length, 1e-6) ** 2 / 12.0)
    return (others.sum(axis=1) >= 2) & (tilt > np.maximum(2.0 * np.radians(cfg.match_angle_deg), 3.0 * sd))


def _around(lines: list[PlantingLine], cfg: LineFitConfig) -> np.ndarray:
    """(L, L) mask: line ``j`` is around line ``k`` (midpoints within ``k``'s length and twice
    ``row_spacing_max``)."""
    mids = np.array([ln.midpoint for ln in lines]).reshape(-1, 2)
    reach = np.array([ln.length for ln in lines])[:, None] + 2.0 * cfg.row_spacing_max
    return np.linalg.norm(mids[None, :] - mids[:, None], axis=2) <= reach


DRIFT_REACH_SPACINGS = 3.5
"""The lines around a hypothesis, for its drift: within this many measured line spacings of it."""


def _drifting_hypotheses(points: np.ndarray, hyp: np.ndarray, ext: np.ndarray, lines: list[PlantingLine],
                         cfg: LineFitConfig, scale: LineScale) -> np.ndarray:
    """(H,) mask of the hypotheses (supports ``ext``) that drift from one planting line to the next.

    The planting lines of a block are parallel curves, so the plants of one line keep their offset
    from the curve of each line around it.  A straight hypothesis from the end of one planting line
    into the next -- where the rows bend and are sparse (the vineyard profile's 40 m rows, bowing
    1 m, with 30 % of the vines dropped), at an angle within the parallel tolerance that
    :func:`_across_block` cannot tell from a bend -- explains as many plants as a piece of either;
    CORAL takes it, and each row is left in two halves on two lines.  A hypothesis whose inliers
    drift against the found lines around it (:func:`_drift_votes`) -- against at least two of them,
    and against more of their plants than it keeps its offset to -- does not compete."""
    if len(lines) < 2 or scale.line_spacing <= 0 or not len(hyp):
        return np.zeros(len(hyp), dtype=bool)
    idx, owner = np.nonzero(local_inliers(points, hyp, ext, 0.0, scale.tolerance))
    vote, drift = _drift_votes(points, idx, owner, np.bincount(owner, minlength=len(hyp)), hyp, lines,
                               cfg, scale)
    sizes = np.array([len(ln.plants) for ln in lines], dtype=float)
    against = (vote & drift) @ sizes
    return ((vote & drift).sum(axis=1) >= 2) & (against > (vote & ~drift) @ sizes)


def _drift_votes(points: np.ndarray, idx: np.ndarray, owner: np.ndarray, count: np.ndarray,
                 axes: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                 scale: LineScale) -> tuple[np.ndarray, np.ndarray]:
    """``(vote, drift)``, (K, L) each, of K hypotheses (inliers ``points[idx]`` of hypothesis
    ``owner``, ``count`` inliers each; ``axes`` their (K, 3) lines) against the found ``lines``.
    ``vote[k, j]``: line j is around hypothesis k (within 15 deg, its curve within
    ``DRIFT_REACH_SPACINGS`` measured line spacings of k's inliers on average, beside at least half of
    them and ``min_line_plants``).  ``drift[k, j]``: the offsets of k's inliers from j's curve
    (:func:`line_curve`) change along k -- least-squares slope times the inliers' spread along it
    (sqrt(12 var): the span of an even spread) -- by more than half the measured line spacing and
    3 standard errors of that change (scatter ``sigma``).  A piece of a planting line keeps its
    offset, to within the noise; one that runs into the next line changes it by that line's
    offset, less the hypothesis's width."""
    k_ = len(axes)
    vote = np.zeros((k_, len(lines)), dtype=bool)
    drift = np.zeros_like(vote)
    if not len(idx):
        return vote, drift
    limit = 0.5 * scale.line_spacing
    reach = DRIFT_REACH_SPACINGS * scale.line_spacing
    half = CURVE_WINDOW_SPACINGS * scale.spacing
    sigma = max(scale.sigma, 1e-3)
    p = points[idx]
    for j, other in enumerate(lines):
        near = angle_between(axes, other.line) <= np.radians(15.0)
        if not near.any():
            continue
        dj = other.direction
        own = points[other.plants]
        t_j = own @ dj
        t = p @ dj
        inside = near[owner] & (t >= t_j.min()) & (t <= t_j.max())
        if not inside.any():
            continue
        t, w = t[inside], owner[inside]
        o = p[inside] @ other.line[:2] - other.line[2]
        o -= line_curve(t_j, own @ other.line[:2] - other.line[2], t, half)
        n = np.bincount(w, minlength=k_)
        nn = np.maximum(n, 1)
        mt, mo = np.bincount(w, t, k_) / nn, np.bincount(w, o, k_) / nn
        dt = t - mt[w]
        stt = np.maximum(np.bincount(w, dt * dt, k_), 1e-12)
        span = np.sqrt(12.0 * stt / nn)
        change = np.abs(np.bincount(w, dt * (o - mo[w]), k_) / stt) * span
        vote[:, j] = (n >= np.maximum(cfg.min_line_plants, 0.5 * count)) & (np.abs(mo) <= reach)
        drift[:, j] = vote[:, j] & (change > np.maximum(limit, 3.0 * sigma * span / np.sqrt(stt)))
    return vote, drift


STANDS_OUT_P = 1e-4
"""Chance of so many points in a sparse line's band, at the density of the points beside it, below
which the line is not a chance alignment (:func:`_stands_out`)."""


def _stands_out(points: np.ndarray, ln: PlantingLine, scale: LineScale, cfg: LineFitConfig) -> bool:
    """Whether a sparse line's plants are far denser along it than the points beside it: a scan
    statistic (Kulldorff 1997) with a Poisson background.  Beside the line (from the tolerance out to
    half the spacing between lines, along its extent) lie ``m`` points over ``(w - tol) / tol`` times
    the band's area; its ``n`` plants are a chance alignment when Poisson((m + 1) tol / (w - tol))
    reaches ``n`` with probability above :data:`STANDS_OUT_P`.  A far line seen only through the
    gaps of a near one holds a few plants metres apart with nothing around them; clutter aligned by
    chance, or plants of several lines, have as many points around as in the band."""
    lo, hi = sorted((float(ln.start @ ln.direction), float(ln.end @ ln.direction)))
    return _scan_p(points, ln.line, ln.direction, lo, hi, len(ln.plants), scale, cfg) < STANDS_OUT_P


def _scan_p(points: np.ndarray, line: np.ndarray, d: np.ndarray, lo: float, hi: float, n: int,
            scale: LineScale, cfg: LineFitConfig) -> float:
    """Chance of ``n`` points in the band of ``line`` (normal form, direction ``d``, from ``lo`` to
    ``hi`` along it) at the density of the points beside it (:func:`_stands_out`); 1 where the lines
    are too close for a band beside."""
    tol = scale.tolerance
    w = 0.5 * (scale.line_spacing if scale.line_spacing > 0 else cfg.row_spacing_min)
    if w <= 2.0 * tol:
        return 1.0
    t = points @ d
    r = np.abs(points @ line[:2] - line[2])
    beside = int(np.count_nonzero((t >= lo) & (t <= hi) & (r > tol) & (r <= w)))
    expected = (beside + 1) * tol / (w - tol)
    return float(poisson.sf(n - 1, expected))


def _drop_stray_lines(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                      scale: LineScale) -> list[PlantingLine]:
    """Short lines (fewer than 3 x ``min_line_plants`` plants) beside long ones are kept only when they
    run parallel to the nearest long line (planting lines of a block are parallel; within the
    parallel tolerance or 3 standard deviations of the short line's direction) and are not a
    stretch of it: across the rows they are a chance alignment of clutter and plants of several
    lines; on a long line (within twice the tolerance of its polyline, near its extent) they are a
    piece of it; between two far longer lines (:func:`_fragment_between`) they are kept only where
    they stand out of the ground beside them (:func:`_stands_out`).  The plants of a dropped line
    within the tolerance of the long line join it."""
    keep, extra, _ = _stray_line_verdicts(points, lines, cfg, scale)
    out = []
    for k, ln in enumerate(lines):
        if not keep[k]:
            continue
        if k in extra:
            verts = ln.vertices
            ln = _chain_line(points, [(ln.line, np.concatenate([ln.plants, *extra[k]]))])
            ln.vertices = verts
        out.append(ln)
    return out


def _stray_line_verdicts(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig, scale: LineScale,
                         ) -> tuple[np.ndarray, dict[int, list[np.ndarray]], np.ndarray]:
    """:func:`_drop_stray_lines`' verdicts: (L,) mask of the lines kept, per long line the plants of
    the dropped lines that join it, and (L,) mask of the lines dropped for running across the
    nearest long line's block (within reach of it)."""
    keep = np.ones(len(lines), dtype=bool)
    tilted = np.zeros(len(lines), dtype=bool)
    extra: dict[int, list[np.ndarray]] = {}
    if len(lines) < 2:
        return keep, extra, tilted
    sizes = np.array([len(ln.plants) for ln in lines])
    # a long line across the block (clutter aligned with plants of several lines) is no reference
    long_ = np.flatnonzero((sizes >= 3 * cfg.min_line_plants) & ~_off_block(lines, cfg, scale))
    if not len(long_):
        return keep, extra, tilted
    tol = scale.tolerance
    reach = 1.5 * cfg.row_spacing_max
    reach_along = cfg.gap_spacings * scale.spacing
    long_start = np.array([lines[j].start[:2] for j in long_])
    long_end = np.array([lines[j].end[:2] for j in long_])
    for k in np.flatnonzero(sizes < 3 * cfg.min_line_plants):
        ln = lines[k]
        dist = segment_distances(ln.midpoint[None, :2], long_start, long_end)[0]
        j = int(long_[np.argmin(dist)])
        pk = points[ln.plants]
        # across: beyond the parallel tolerance and beyond 3 standard deviations of the short line's
        # direction (total least squares: scatter / sqrt(S_tt)); a few plants' noise tilts it more
        sd = _direction_sd(pk, ln, scale)
        across = angle_between(ln.line, lines[j].line) > max(np.radians(cfg.match_angle_deg), 3.0 * sd)
        if dist.min() > reach:
            # beyond the blocks (a headland, the ground between two blocks): a line along the nearest
            # block may be a sparse planting line there; across it, only if it stands out of the
            # ground beside it (clutter aligns by chance somewhere over a large headland)
            keep[k] = not across or _stands_out(points, ln, scale, cfg)
            continue
        on = planting_line_distances(pk, lines[j])
        t = pk @ lines[j].direction
        dj = lines[j].direction
        lo, hi = sorted((float(lines[j].start @ dj), float(lines[j].end @ dj)))
        inside = (t >= lo - reach_along) & (t <= hi + reach_along)
        if across or np.mean((on <= 2.0 * tol) & inside) >= 0.5:
            keep[k], tilted[k] = False, across
            extra.setdefault(j, []).append(ln.plants[(on <= tol) & inside])
        elif _fragment_between(points, lines, k, j, long_, sizes, scale, reach_along):
            keep[k] = _stands_out(points, ln, scale, cfg)
    return keep, extra, tilted


FRAGMENT_RATIO = 4.0
"""A short line between two long lines holding at least this many times its plants each is a
fragment of a line there (:func:`_fragment_between`)."""


def _fragment_between(points: np.ndarray, lines: list[PlantingLine], k: int, j: int, long_: np.ndarray,
                      sizes: np.ndarray, scale: LineScale, reach_along: float) -> bool:
    """Whether short line ``k`` lies between two long lines (``long_``; ``j`` the nearest), the nearest
    on each side within 1.5 measured line spacings and along its plants, each with
    ``FRAGMENT_RATIO`` times its plants: a planting line between two lines of a block runs along them,
    so a few plants there are a line seen in part (standing out of the ground beside it) or clutter
    aligned by chance.  Offsets and extents are along line ``j`` (a few plants' own direction is
    uncertain)."""
    d = lines[j].direction
    nrm = np.array([-d[1], d[0]])
    p = points[lines[k].plants]
    t, r = p @ d, p @ nrm
    lo, hi, mid, own = float(t.min()), float(t.max()), float(np.mean(t)), float(np.mean(r))
    sides = set()
    for i in long_:
        a, b = sorted((float(lines[i].start @ d), float(lines[i].end @ d)))
        if b < lo - reach_along or a > hi + reach_along or sizes[i] < FRAGMENT_RATIO * sizes[k] \
                or abs(lines[i].direction @ d) < np.cos(np.radians(15.0)):
            continue
        off = lateral(lines[i].line, d, nrm, mid) - own
        if 2.0 * scale.tolerance < abs(off) <= 1.5 * scale.line_spacing:
            sides.add(np.sign(off))
    return len(sides) == 2


def _direction_sd(plants: np.ndarray, ln: PlantingLine, scale: LineScale) -> float:
    """Standard deviation (rad) of a line's direction fitted to its plants (total least squares:
    scatter / sqrt(S_tt), the scatter at least the farm's ``sigma``)."""
    t = plants @ ln.direction
    return max(scale.sigma, ln.rms) / np.sqrt(max(float(np.sum((t - t.mean()) ** 2)), 1e-9))


def _parallel_short_lines(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                          scale: LineScale) -> list[PlantingLine]:
    """The planting lines of a block are parallel.  A short line (fewer than 3 x ``min_line_plants``
    plants) at more than the parallel tolerance to the lines beside it (within 1.5 x
    ``row_spacing_max``; their plant-weighted direction) was tilted by its few plants' scatter and the
    clutter its tilted axis picked up; a line of the neighbours' direction through its plants and the
    free plants there (the offset holding most of them within the tolerance) that holds at least as
    many plants replaces it (the plants it leaves are free).  Tilted beyond 3 standard deviations of
    its own direction too (TLS: scatter / sqrt(S_tt)), it runs across the block -- a chance alignment
    of clutter and plants of two lines (7 plants 13-24 deg off, direction known to ~1 deg): the refit
    replaces it when it holds ``min_line_plants`` plants, else it goes."""
    if len(lines) < 2:
        return lines
    tol = scale.tolerance
    sizes = np.array([len(ln.plants) for ln in lines])
    arr = np.array([ln.line for ln in lines])
    dirs = direction(arr)
    ang = angle_between(arr[:, None, :], arr[None, :, :])
    held = np.zeros(len(points), dtype=bool)
    held[np.concatenate([ln.plants for ln in lines])] = True
    reach = 1.5 * cfg.row_spacing_max
    min_ang = np.radians(cfg.match_angle_deg)
    out = list(lines)
    drop: set[int] = set()
    starts = np.array([ln.start[:2] for ln in lines])
    ends = np.array([ln.end[:2] for ln in lines])
    for k in np.flatnonzero(sizes < 3 * cfg.min_line_plants):
        ln = out[k]
        near = segment_distances(ln.midpoint[None, :2], starts, ends)[0] <= reach
        near &= ang[k] < np.radians(30.0)
        near[k] = False
        if not near.any() or np.all(ang[k, near] <= min_ang):
            continue
        w = sizes[near].astype(float)
        dn = dirs[near] * np.sign(dirs[near] @ dirs[k])[:, None]
        d = (w[:, None] * dn).sum(axis=0)
        d /= np.linalg.norm(d)
        tilt = float(angle_between(np.r_[-d[1], d[0], 0.0], ln.line))
        if tilt <= min_ang:
            continue
        sd = _direction_sd(points[ln.plants], ln, scale)
        across = tilt > max(min_ang, 3.0 * sd)
        nrm = np.array([-d[1], d[0]])
        t_k = points[ln.plants] @ d
        r_k = points[ln.plants] @ nrm
        cand = np.r_[ln.plants, np.flatnonzero(~held)]
        tc, rc = points[cand] @ d, points[cand] @ nrm
        # the free plants there: along its plants, and across no farther than they spread (a line
        # that another stretch of free plants holds is that line's, not this one's refit)
        cand = cand[(tc >= t_k.min() - cfg.gap_spacings * scale.spacing)
                    & (tc <= t_k.max() + cfg.gap_spacings * scale.spacing)
                    & (rc >= r_k.min() - tol) & (rc <= r_k.max() + tol)]
        if len(cand) < cfg.min_line_plants:
            if across:
                drop.add(k)
                held[ln.plants] = False
            continue
        off = points[cand] @ nrm
        srt = np.sort(off)
        # the offset whose band of +-tol holds most of the candidates (the first such, then their mean)
        count = np.searchsorted(srt, srt + 2.0 * tol, side="right") - np.arange(len(srt))
        lo = srt[int(np.argmax(count))]
        inl = cand[(off >= lo) & (off <= lo + 2.0 * tol)]
        c = float(np.mean(points[inl] @ nrm))
        inl = cand[np.abs(off - c) <= tol]
        if len(inl) < (cfg.min_line_plants if across else len(ln.plants)):
            if across:
                drop.add(k)
                held[ln.plants] = False
            continue
        new = _chain_line(points, [(np.r_[nrm, c], inl)])
        held[ln.plants] = False
        held[inl] = True
        out[k] = new
    return [ln for k, ln in enumerate(out) if k not in drop]


CURVE_WINDOW_SPACINGS = 24.0
"""Half-width (in-row spacings) of the local quadratic a long line's curve is fitted with: the window
the scale is measured over (:func:`osiris_ros.reasoning.scale.estimate_scale`, a parabola there)."""


def line_curve(t: np.ndarray, r: np.ndarray, tq: np.ndarray, half_width: float) -> np.ndarray:
    """Lateral offset at ``tq`` of the smooth curve through plants at ``(t, r)`` (coordinate along a
    line, signed offset from it): local quadratic regression with tricube weights over
    ``half_width``, evaluated at knots an eighth of that apart and interpolated linearly between
    them; beyond the plants' ends the curve goes on along its tangent at the end."""
    o = np.argsort(t, kind="stable")
    t, r = t[o], r[o]
    t_lo, t_hi = float(t[0]), float(t[-1])
    n_knots = int(np.ceil((t_hi - t_lo) / max(half_width / 8.0, 1e-6))) + 1
    knots = np.linspace(t_lo, t_hi, max(n_knots, 2))
    # each knot's window of plants (K, B): a long line's knots see a few tens of its plants each
    lo = np.searchsorted(t, knots - half_width)
    width = np.searchsorted(t, knots + half_width, side="right") - lo
    idx = lo[:, None] + np.arange(int(width.max()))[None, :]
    inside = idx < (lo + width)[:, None]
    idx = np.minimum(idx, len(t) - 1)
    dt = t[idx] - knots[:, None]
    rw = r[idx]
    u = np.abs(dt)
    u *= 1.0 / half_width
    c = u * u  # tricube weights, in place (products: a float power costs ~20x more)
    c *= u
    np.subtract(1.0, c, out=c)
    np.maximum(c, 0.0, out=c)
    c *= inside
    w = c * c
    w *= c
    w1 = w * dt
    w2 = w1 * dt
    w3 = w2 * dt
    m = [w.sum(axis=1), w1.sum(axis=1), w2.sum(axis=1), w3.sum(axis=1),
         np.multiply(w3, dt, out=w3).sum(axis=1)]
    b = [np.multiply(w, rw, out=c).sum(axis=1), np.multiply(w1, rw, out=u).sum(axis=1), (w2 * rw).sum(axis=1)]
    # the symmetric 3 x 3 normal equations of every knot at once (Cramer's rule): value c0, slope c1;
    # where the plants in the window do not determine a parabola (det small against its terms), a
    # line, else their weighted mean
    m0, m1, m2, m3, m4 = m
    m0 = m0 + 1e-12
    c00, c01, c02 = m2 * m4 - m3 * m3, m2 * m3 - m1 * m4, m1 * m3 - m2 * m2
    det = m0 * c00 + m1 * c01 + m2 * c02
    quad = det > 1e-3 * m0 * m2 * m4
    det = np.where(quad, det, 1.0)
    c0 = (b[0] * c00 + b[1] * c01 + b[2] * c02) / det
    c1 = (b[0] * c01 + b[1] * (m0 * m4 - m2 * m2) + b[2] * (m1 * m2 - m0 * m3)) / det
    det2 = m0 * m2 - m1 * m1
    lin = det2 > 1e-3 * m0 * m2
    det2 = np.where(lin, det2, 1.0)
    c0 = np.where(quad, c0, np.where(lin, (b[0] * m2 - b[1] * m1) / det2, b[0] / m0))
    c1 = np.where(quad, c1, np.where(lin, (m0 * b[1] - m1 * b[0]) / det2, 0.0))
    out = np.interp(tq, knots, c0)
    out = np.where(tq < t_lo, c0[0] + c1[0] * (tq - t_lo), out)
    return np.where(tq > t_hi, c0[-1] + c1[-1] * (tq - t_hi), out)


def _curve_members(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                   scale: LineScale) -> list[PlantingLine]:
    """The plants of each planting line: those of its straight pieces and the free plants near its
    own smooth curve (:func:`_follow_curves`), then one plant per in-row step
    (:func:`_too_close_plants`)."""
    if not lines:
        return lines
    members = _follow_curves(points, lines, cfg, scale)
    steps = np.concatenate([np.diff(t) for _, t, _ in members])
    short, med, var_j = _short_step(steps, scale.plant_sigma)
    out = []
    for ln, (idx, t, r) in zip(lines, members, strict=True):
        keep = _too_close_plants(t, r, short, max(scale.plant_sigma, 1e-3), med, var_j) \
            if short > 0 else np.ones(len(idx), dtype=bool)
        if keep.all() and len(idx) == len(ln.plants) and np.array_equal(np.sort(idx), np.sort(ln.plants)):
            out.append(ln)
            continue
        verts = ln.vertices
        new = _chain_line(points, [(ln.line, idx[keep])])
        new.vertices = verts
        out.append(new)
    return out


def _follow_curves(points: np.ndarray, lines: list[PlantingLine], cfg: LineFitConfig,
                   scale: LineScale) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A planting line is a smooth curve, not a chain of straight pieces: a long line (at least 3 x
    ``min_line_plants`` plants) takes the free plants within the plant tolerance of its curve (a
    local quadratic along it, :func:`line_curve`, fitted to its plants and again to those within the
    tolerance of the first fit; within ``gap_spacings`` in-row spacings beyond its ends, along its
    end tangent) that no other line is nearer to: the plants of a bending line that its straight
    pieces' bands left out, where the bend is largest, at its ends.  (Its plants off the curve stay:
    at 0.25 m noise a curve fitted through a line's plants and the clutter among them moves with
    them, and dropping the plants beyond its tolerance cost recall as much as it gained precision.)
    Returns per line its plants, their coordinates along it and offsets from its curve (a short
    line's: from its axis), in order along it."""
    tol = scale.plant_tolerance
    reach = cfg.gap_spacings * scale.spacing
    half = CURVE_WINDOW_SPACINGS * scale.spacing
    held = np.zeros(len(points), dtype=bool)
    held[np.concatenate([ln.plants for ln in lines])] = True
    free = np.flatnonzero(~held)
    p_free = points[free]
    dist = np.full((len(free), len(lines)), np.inf)
    off_free = np.zeros((len(free), len(lines)))
    t_free = np.zeros((len(free), len(lines)))
    kept = []
    for k, ln in enumerate(lines):
        d, nrm = ln.direction, ln.line[:2]
        p = points[ln.plants]
        t, r = p @ d, p @ nrm - ln.line[2]
        kept.append((ln.plants, t, r))
        if len(t) < 3 * cfg.min_line_plants:
            continue
        tf = p_free @ d
        wide = tol + 2.0 * float(np.abs(r).max())  # the curve stays within its plants' offsets
        near = np.flatnonzero((tf >= t.min() - reach) & (tf <= t.max() + reach)
                              & (np.abs(p_free @ nrm - ln.line[2]) <= wide))
        tq = np.r_[t, tf[near]]
        fit = line_curve(t, r, tq, half)
        on = np.abs(r - fit[: len(t)]) <= tol
        if on.sum() < 2 * cfg.min_line_plants:
            continue
        if not on.all():  # refitted to the plants within the tolerance (else that is the same fit)
            fit = line_curve(t[on], r[on], tq, half)
        kept[k] = (ln.plants, t, r - fit[: len(t)])
        off_free[near, k] = points[free[near]] @ nrm - ln.line[2] - fit[len(t):]
        t_free[near, k] = tf[near]
        dist[near, k] = np.abs(off_free[near, k])
    out = []
    if free.size:
        best = np.argmin(dist, axis=1)
        ok = dist[np.arange(len(free)), best] <= tol
    for k, (idx, t, r) in enumerate(kept):
        if free.size:
            j = np.flatnonzero(ok & (best == k))
            idx, t, r = np.r_[idx, free[j]], np.r_[t, t_free[j, k]], np.r_[r, off_free[j, k]]
        o = np.argsort(t, kind="stable")
        out.append((idx[o], t[o], r[o]))
    return out


def _short_step(steps: np.ndarray, sigma: float) -> tuple[float, float, float]:
    """``(short, spacing, step variance)`` of the planting lines' consecutive-plant steps: the median
    step of about one spacing, the spread of a step (from the upper quartile, so that the short
    steps clutter makes do not widen it; at least what two positions scattered by ``sigma`` give
    and 5 % of the spacing, for an exact grid) less the positions' part, and ``short`` = the median
    less 3 standard deviations: a step shorter than that is not between two plants of the line (0
    with fewer than 10 steps)."""
    if steps.size < 10:
        return 0.0, 0.0, 0.0
    med = median(steps)
    one = steps[steps <= 1.5 * med]
    med = median(one)
    sd = max((float(np.percentile(one, 75)) - med) / 0.6745, np.sqrt(2.0) * sigma, 0.05 * med)
    return med - 3.0 * sd, med, max(sd * sd - 2.0 * sigma * sigma, 0.0)


def _too_close_plants(t: np.ndarray, r: np.ndarray, short: float, sig: float, spacing: float,
                      var_step: float) -> np.ndarray:
    """A planting line holds one plant per in-row step: of two consecutive plants (coordinates ``t``
    along the line, in order, offsets ``r`` from its curve) closer than ``short``, one is a stray
    plant; the one less likely a plant of the line goes (:func:`_plant_log_likelihood`: its offset
    and the steps to its neighbours; the stray one is uniform over the band, alike for both), the
    closest pair first.  Returns the mask of the plants kept."""
    keep = np.ones(len(t), dtype=bool)
    while True:
        kk = np.flatnonzero(keep)
        st = np.diff(t[kk])
        if not st.size or st.min() >= short:
            return keep
        a = int(np.argmin(st))
        nb = kk[max(a - 1, 0): a + 3]  # the pair and its neighbours along the line
        pair = kk[a: a + 2]
        ll = [_plant_log_likelihood(t, r, x, nb[nb != y], sig, spacing, var_step)
              for x, y in (pair, pair[::-1])]
        keep[pair[1] if ll[0] >= ll[1] else pair[0]] = False


def _plant_log_likelihood(t: np.ndarray, r: np.ndarray, x: int, seq: np.ndarray, sig: float, spacing: float,
                          var_step: float) -> float:
    """Log-likelihood of plant ``x`` of a line (coordinates ``t`` along it, offsets ``r`` from its
    curve) as a plant of the line between its neighbours ``seq`` (indices in order along the line,
    ``x`` among them): its offset, Gaussian of ``sig``, and the steps to its neighbours, each ``k``
    in-row spacings (``k`` the nearest whole number, at least 1) with variance ``2 sig^2 + k
    var_step``."""
    st = np.abs(np.diff(t[seq]))
    k = np.maximum(np.round(st / spacing), 1.0)
    var = 2.0 * sig * sig + k * var_step
    steps = float(np.sum(-0.5 * (st - k * spacing) ** 2 / var - 0.5 * np.log(var)))
    return -0.5 * (r[x] / sig) ** 2 + steps


def _stray_pieces(points: np.ndarray, segments, chains: list[list[int]], cfg: LineFitConfig,
                  scale: LineScale) -> set[int]:
    """Pieces left on their own (chains of one piece) whose plants lie mostly on a longer piece's line
    (one with more plants; at least twice as many for a piece of ``2 x min_line_plants`` plants or
    more) where it is within that piece's reach: a hypothesis across the rows that took a few plants
    of each, or a short piece of a row tilted by the noise of its few plants; they are released to
    the longer pieces."""
    sizes = np.array([len(i) for _, i in segments])
    small = [c[0] for c in chains if len(c) == 1]
    if not small or len(segments) < 2:
        return set()
    lines = np.array([ln for ln, _ in segments])
    ext = support_extents(points, lines, [i for _, i in segments])
    reach = cfg.gap_spacings * scale.spacing
    out = set()
    for k in small:
        idx = segments[k][1]
        d = local_distances(points[idx], lines, ext, reach)
        d[:, sizes <= (sizes[k] if sizes[k] < 2 * cfg.min_line_plants else 2 * sizes[k] - 1)] = np.inf
        dk = d.min(axis=1)
        near = np.isfinite(dk)  # within a longer piece's reach
        if near.sum() >= min(3, len(idx)) and np.mean(dk[near] <= scale.tolerance) >= 0.5:
            out.add(int(k))
    return out


def grow_segments(points: np.ndarray, segments, cfg: LineFitConfig, scale: LineScale,
                  sticky: np.ndarray | None = None, passes: int = 8) -> list[tuple[np.ndarray, np.ndarray]]:
    """Extend straight pieces along their axis over the plants no piece holds: a free plant within
    the line tolerance of a piece's line and at most ``gap_spacings`` in-row spacings beyond its
    ends joins the nearest such piece (repeated, so a piece walks over a stretch the relaxation left
    unexplained but that lies on its line).  Beyond its ends a piece extends along the TLS line of
    its last ``2 x min_line_plants`` plants there (a long piece of a bending row leaves its straight
    line at its ends)."""
    if not segments:
        return segments
    lines = np.array([ln for ln, _ in segments])
    members = [np.asarray(i) for _, i in segments]
    taken = np.zeros(len(points), dtype=bool)
    for i in members:
        taken[i] = True
    reach = cfg.gap_spacings * scale.spacing
    m_end = 2 * cfg.min_line_plants
    dirs = direction(lines)
    free = np.flatnonzero(~taken)
    gate_of = scale.tolerance * (np.where(sticky, 1.5, 1.0) if sticky is not None else np.ones(len(points)))
    # distances of the free plants to every piece; a pass changes only the pieces that grew, so only
    # their columns are computed again (and the rows of the plants taken go)
    d = _grow_distances(points, points[free], lines, members, np.arange(len(lines)), m_end, reach) \
        if free.size else None
    for _ in range(passes if free.size else 0):
        near = np.argmin(d, axis=1)
        ok = d[np.arange(len(free)), near] <= gate_of[free]
        if not np.any(ok):
            break
        grown = np.unique(near[ok])
        for k in grown:
            members[k] = np.r_[members[k], free[ok & (near == k)]]
        free, d = free[~ok], d[~ok]
        if not free.size:
            break
        d[:, grown] = _grow_distances(points, points[free], lines, members, grown, m_end, reach)
    return [(ln, m[np.argsort(points[m] @ dk)]) for ln, m, dk in zip(lines, members, dirs, strict=True)]


def _grow_distances(points: np.ndarray, pf: np.ndarray, lines: np.ndarray, members: list[np.ndarray],
                    cols: np.ndarray, m_end: int, reach: float) -> np.ndarray:
    """(F, len(cols)) distances of free plants ``pf`` to the pieces ``cols`` (:func:`grow_segments`):
    within a short piece's support + ``reach``, within a long piece's support, and beyond a long
    piece's ends to the lines of its end plants."""
    mem = [members[k] for k in cols]
    ext = support_extents(points, lines[cols], mem)
    size = np.array([len(m) for m in mem])
    short = size < 2 * m_end
    d = local_distances(pf, lines[cols], ext, 0.0)
    d[:, short] = local_distances(pf, lines[cols][short], ext[short], reach)
    long_ = np.flatnonzero(~short)
    if long_.size:  # beyond its ends, a long piece reaches along the lines of its end plants
        d[:, long_] = _end_distances(points, pf, lines[cols][long_], [mem[k] for k in long_],
                                     ext[long_], m_end, reach, d[:, long_])
    return d


def _end_distances(points: np.ndarray, pf: np.ndarray, lines: np.ndarray, members: list[np.ndarray],
                   ext: np.ndarray, m_end: int, reach: float, d: np.ndarray) -> np.ndarray:
    """Distances (F, L) of plants ``pf`` to pieces ``lines`` (supports ``ext``, plants ``members``, at
    least ``m_end`` each): ``d`` within a support, beyond its first (last) plant the distance to the TLS
    line of its first (last) ``m_end`` plants, within ``reach`` of them."""
    dirs = direction(lines)
    size = np.array([len(m) for m in members])
    flat = np.concatenate(members)
    owner = np.repeat(np.arange(len(lines)), size)
    srt = flat[np.lexsort((np.einsum("ij,ij->i", points[flat], dirs[owner]), owner))]
    start = np.r_[0, np.cumsum(size)[:-1]]
    k = np.arange(m_end)
    # (2L, m_end) plants: the first and the last m_end of each piece along it
    end = srt[np.stack([start[:, None] + k, (start + size - m_end)[:, None] + k], axis=1).reshape(-1, m_end)]
    pe = points[end]
    el, _ = tls_lines(pe)
    te = np.einsum("imj,ij->im", pe, direction(el))
    de = local_distances(pf, el, np.column_stack([te.min(axis=1), te.max(axis=1)]), reach)
    t = pf @ dirs.T
    return np.where(t < ext[:, 0], de[:, 0::2], np.where(t > ext[:, 1], de[:, 1::2], d))


@dataclass
class _Piece:
    """A straight piece in its own frame: direction d, coordinates t of its plants along d."""

    line: np.ndarray
    idx: np.ndarray
    t: np.ndarray
    t_mean: float
    s_tt: float
    rms: float


def _pieces(points: np.ndarray, segments) -> list[_Piece]:
    if not segments:
        return []
    lines = np.array([ln for ln, _ in segments]).reshape(-1, 3)
    sizes = np.array([len(i) for _, i in segments], dtype=np.int64)
    m = len(segments)
    owner = np.repeat(np.arange(m), sizes)
    p = points[np.concatenate([np.asarray(i, dtype=np.int64) for _, i in segments])]
    d = direction(lines)
    t = p[:, 0] * d[owner, 0] + p[:, 1] * d[owner, 1]
    r = p[:, 0] * lines[owner, 0] + p[:, 1] * lines[owner, 1] - lines[owner, 2]
    cnt = np.maximum(sizes, 1)
    t_mean = np.bincount(owner, t, minlength=m) / cnt
    s_tt = np.bincount(owner, (t - t_mean[owner]) ** 2, minlength=m)
    rms = np.sqrt(np.bincount(owner, r * r, minlength=m) / cnt)
    ts = np.split(t, np.cumsum(sizes)[:-1])
    return [_Piece(ln, idx, tk, float(mu), float(st), float(rk))
            for (ln, idx), tk, mu, st, rk in zip(segments, ts, t_mean, s_tt, rms, strict=True)]


def _held(n: int, pcs: list[_Piece]) -> np.ndarray:
    """(n,) mask of the plants some piece holds."""
    held = np.zeros(n, dtype=bool)
    if pcs:
        held[np.concatenate([p.idx for p in pcs])] = True
    return held


def chain_segments(points: np.ndarray, segments, cfg: LineFitConfig, scale: LineScale) -> list[list[int]]:
    """Join straight pieces that continue one planting line (a line that bends, one split between two
    labels, one with missing plants).  Tolerances come from the measured scatter ``sigma``: the two
    fitted pieces must meet sideways, at the junction, within the line tolerance plus 3 standard
    deviations of their extrapolated positions (``s^2/n + (t - t_mean)^2 s^2 / S_tt`` each, Deming /
    total-least-squares line variance) and at an angle within 3 standard deviations of their directions
    (at least the parallel tolerance), never farther than ~1/3 of the spacing between lines.
    Overlapping pieces are merged (the closest first); a piece continues into the nearest piece after
    its end (mutually nearest); no chain holds two pieces side by side (overlapping along the line
    and apart sideways: two planting lines).  A gap longer than ``gap_spacings`` in-row spacings is
    bridged only when the neighbouring lines on both sides have plants in it (missing plants inside a
    row); a gap that the neighbours share is an alley across the rows and ends the line; without
    neighbours the gap must stay below ``line_gap``.  Returns groups of segment indices."""
    m = len(segments)
    if m == 0:
        return []
    pcs = _pieces(points, segments)
    held = _held(len(points), pcs)
    lines = np.array([p.line for p in pcs])
    d = direction(lines)
    ang = angle_between(lines[:, None, :], lines[None, :, :])
    tol = scale.tolerance
    sig = max(scale.sigma, 1e-3)
    cap_side = 0.35 * (scale.line_spacing if scale.line_spacing > 0 else cfg.row_spacing_max)
    min_ang = np.radians(cfg.match_angle_deg)
    g_in = cfg.gap_spacings * scale.spacing
    overlaps, seq = [], []
    # side by side: two near-parallel pieces that overlap along the line by more than two in-row
    # spacings and lie apart sideways are two planting lines; a chain never holds both
    conflict = np.zeros((m, m), dtype=bool)
    pairs = np.argwhere(np.triu(ang < np.radians(15.0), k=1))
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        # every piece's extent and mean along every piece's direction: (m pieces, m directions)
        sizes = np.array([len(p.idx) for p in pcs])
        first = np.r_[0, np.cumsum(sizes)[:-1]]
        t_all = points[np.concatenate([p.idx for p in pcs])] @ d.T
        t_lo, t_hi = np.minimum.reduceat(t_all, first, axis=0), np.maximum.reduceat(t_all, first, axis=0)
        t_mean = np.add.reduceat(t_all, first, axis=0) / sizes[:, None]
        sgn = np.where(np.einsum("pk,pk->p", d[i], d[j]) >= 0, 1.0, -1.0)
        dij = d[i] * sgn[:, None]  # along piece i, pointing as piece j
        nrm = np.column_stack([-dij[:, 1], dij[:, 0]])

        def extent(k):  # (lo, hi, mean) of pieces k along dij
            lo, hi, mu = t_lo[k, i], t_hi[k, i], t_mean[k, i]
            return np.where(sgn > 0, lo, -hi), np.where(sgn > 0, hi, -lo), sgn * mu

        lo_i, hi_i, mu_i = extent(i)
        lo_j, hi_j, mu_j = extent(j)
        i_first = lo_i <= lo_j
        a, b = np.where(i_first, i, j), np.where(i_first, j, i)
        lo_a, hi_a, mu_a = (np.where(i_first, x, y) for x, y in ((lo_i, lo_j), (hi_i, hi_j), (mu_i, mu_j)))
        lo_b, hi_b, mu_b = (np.where(i_first, y, x) for x, y in ((lo_i, lo_j), (hi_i, hi_j), (mu_i, mu_j)))
        gap = lo_b - hi_a
        o_lo, o_hi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)

        over = o_hi - o_lo > 2.0 * scale.spacing
        t_o = 0.5 * (o_lo + o_hi)
        side_o = np.abs(lateral(lines[a], dij, nrm, t_o) - lateral(lines[b], dij, nrm, t_o))
        clash = over & (side_o > max(2.0 * tol, min(cap_side, 3.0 * tol)))
        conflict[i[clash], j[clash]] = conflict[j[clash], i[clash]] = True
        t_mid = 0.5 * (hi_a + lo_b)
        side = np.abs(lateral(lines[a], dij, nrm, t_mid) - lateral(lines[b], dij, nrm, t_mid))
        s2 = np.maximum(sig, np.array([p.rms for p in pcs])) ** 2
        sxx = np.maximum(np.array([p.s_tt for p in pcs]), 1e-6)
        var = s2[a] / sizes[a] + (t_mid - mu_a) ** 2 * s2[a] / sxx[a] \
            + s2[b] / sizes[b] + (t_mid - mu_b) ** 2 * s2[b] / sxx[b]
        var_ang = s2[a] / sxx[a] + s2[b] / sxx[b]
        # a curving row turns at the junction of two straight pieces: where they meet end to end
        # within the tolerance, a turn of up to twice the parallel tolerance
        tight = (gap <= g_in) & (side <= tol)
        ok = (gap <= cfg.line_gap_max) & (side <= np.minimum(tol + 3.0 * np.sqrt(var), cap_side))
        ok &= ang[i, j] <= np.maximum(min_ang * np.where(tight, 2.0, 1.0), 3.0 * np.sqrt(var_ang))
        for k in np.flatnonzero(ok):
            if gap[k] <= 0:
                overlaps.append((float(side[k]), int(a[k]), int(b[k])))
            else:
                seq.append((float(gap[k]), float(side[k]), int(a[k]), int(b[k]), dij[k], nrm[k],
                            float(hi_a[k]), float(lo_b[k])))
    parent = list(range(m))
    members = {k: [k] for k in range(m)}

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def join(a: int, b: int) -> None:
        ra, rb = root(a), root(b)
        if ra != rb and not conflict[np.ix_(members[ra], members[rb])].any():
            parent[rb] = ra
            members[ra] += members.pop(rb)

    for _side, a, b in sorted(overlaps):  # the closest first
        join(a, b)
    # the pieces whose direction is known within the parallel tolerance (3 sd of the TLS direction)
    # and agrees with their block's are chained first, so that a short piece tilted by noise, or
    # across two lines, between two of them does not cut the line; then all pieces
    sd3 = np.array([3.0 * max(sig, p.rms) / np.sqrt(max(p.s_tt, 1e-9)) for p in pcs])
    big = (sd3 <= min_ang) & ~_off_block_pieces(points, pcs, lines, sd3, cfg)
    for links in ([s for s in seq if big[s[2]] and big[s[3]]], seq):
        best_next: dict[int, tuple[float, int]] = {}
        best_prev: dict[int, tuple[float, int]] = {}
        for k, (gap, _side, a, b, *_rest) in enumerate(links):
            if a not in best_next or gap < best_next[a][0]:
                best_next[a] = (gap, k)
            if b not in best_prev or gap < best_prev[b][0]:
                best_prev[b] = (gap, k)
        for k, (gap, _side, a, b, dij, nrm, t0, t1) in enumerate(links):
            if best_next[a][1] != k or best_prev[b][1] != k or root(a) == root(b):
                continue
            if gap > g_in and not _bridged(points, pcs, held, (a, b), lines, dij, nrm, t0, t1, scale, cfg):
                continue
            join(a, b)
    comps: dict[int, list[int]] = {}
    for k in range(m):
        comps.setdefault(root(k), []).append(k)
    return list(comps.values())


def _off_block_pieces(points: np.ndarray, pcs: list[_Piece], lines: np.ndarray, sd3: np.ndarray,
                      cfg: LineFitConfig) -> np.ndarray:
    """(m,) mask of the pieces turned from their block: from the plant-weighted direction of the other
    pieces around them (their supports within ``row_spacing_max`` of the piece's midpoint; at least
    two) by more than the parallel tolerance and 3 standard deviations of their own direction
    (``sd3``).  A piece of a few plants of a line and the clutter beside them is a well-fitted line
    (rms 0.1 m) tilted by that clutter; as an anchor of the chaining it is the nearest piece after a
    row's piece and cuts the row there (the alley vineyard's seed 4: a 6-plant piece, 3 of them
    clutter, turned 7 deg across a 7 m in-row gap)."""
    m = len(pcs)
    out = np.zeros(m, dtype=bool)
    if m < 3:
        return out
    near = segment_distances(np.array([points[p.idx].mean(axis=0) for p in pcs]),
                              np.array([points[p.idx[np.argmin(p.t)]] for p in pcs]),
                              np.array([points[p.idx[np.argmax(p.t)]] for p in pcs])) <= cfg.row_spacing_max
    np.fill_diagonal(near, False)
    size = np.array([len(p.idx) for p in pcs], dtype=float)
    nrm = _block_normals(lines, near * size[None])
    tilt = angle_between(nrm, lines)
    return (near.sum(axis=1) >= 2) & (tilt > np.maximum(np.radians(cfg.match_angle_deg), sd3))


def _bridged(points, pcs, held, pair, lines, d, nrm, t0, t1, scale: LineScale, cfg: LineFitConfig) -> bool:
    """Whether the gap (t0, t1) along ``d`` between pieces ``pair`` lies inside a planting line: the
    nearest neighbouring pieces on each side (parallel, within ``row_spacing_max`` sideways, reaching
    the gap's surroundings) do not both have a gap of their own (longer than ``gap_spacings`` in-row
    spacings) over one stretch of it (at least half ``gap_spacings`` spacings and 30 % of it, the
    same stretch for both: :func:`.alleys.shared_stretch`); a line at the edge of a block compares
    with the next two lines on its side; with no neighbour at all, the gap is bridged up to ``line_gap``.
    ``held``: (N,) mask of the plants the pieces ``pcs`` hold."""
    a, b = pair
    gap = t1 - t0
    ref = lines[a]
    t_mid = 0.5 * (t0 + t1)
    off_ref = lateral(ref, d, nrm, t_mid)
    cos = np.abs(lines[:, :2] @ ref[:2])
    tol = scale.tolerance
    sides: dict[int, list[tuple[float, int]]] = {1: [], -1: []}
    for k, p in enumerate(pcs):
        if k in pair or cos[k] < np.cos(np.radians(10.0)):
            continue
        tk = points[p.idx] @ d
        if tk.max() < t0 - gap or tk.min() > t1 + gap:
            continue  # not beside the gap
        off = lateral(lines[k], d, nrm, t_mid) - off_ref
        if 2.0 * tol < abs(off) <= 2.5 * cfg.row_spacing_max:
            sides[1 if off > 0 else -1].append((abs(off), k))
    g_in = cfg.gap_spacings * scale.spacing

    def level_gaps(ks: list[int]) -> list[tuple[float, float]]:
        # the plants near these neighbours' lines count, also those no piece holds, but not a lone
        # one (no other plant within 1.5 in-row spacings along the line): clutter in an alley
        dk = local_distances(points, lines[ks], support_extents(points, lines[ks], [pcs[k].idx for k in ks]),
                             gap + g_in)
        near = np.flatnonzero(np.min(dk, axis=1) <= tol)
        t_near = points[near] @ d
        srt = np.argsort(t_near)
        near, t_near = near[srt], t_near[srt]
        step = np.diff(t_near)
        close = np.r_[step <= 1.5 * scale.spacing, False] | np.r_[False, step <= 1.5 * scale.spacing]
        tk = t_near[held[near] | close]
        # their own gaps (their ends count as gaps to infinity), within this one
        edges = np.r_[-np.inf, tk, np.inf]
        g0, g1 = edges[:-1], edges[1:]
        own = (g1 - g0 > g_in) & (g1 > t0) & (g0 < t1)
        return [(max(float(a), t0), min(float(b), t1)) for a, b in zip(g0[own], g1[own], strict=True)]

    levels = []
    for cands in sides.values():
        reach = max(1.25 * cfg.row_spacing_max, 2.5 * min((o for o, _ in cands), default=0.0))
        levels.append(side_levels([c for c in cands if c[0] <= reach], tol))
    levels = [lv for lv in levels if lv]
    if not levels:
        return gap <= cfg.line_gap
    # an alley: the nearest neighbours on both sides (for a line at the edge of the block, the next
    # two lines on its one side) leave a stretch of the gap empty, the same stretch for all: gaps of
    # missing plants, one here and one there beside a longer one, are not an alley
    check = [lv[0] for lv in levels] if len(levels) == 2 else levels[0]
    lo, hi = shared_stretch([level_gaps(ks) for ks in check], len(check))
    return hi - lo < max(0.5 * g_in, 0.3 * gap)


def _chain_line(points: np.ndarray, pieces) -> PlantingLine:
    """One planting line from straight pieces: TLS line of all its plants, polyline through the pieces."""
    idx = np.concatenate([i for _, i in pieces])
    pts = points[idx]
    line, _ = tls_fit(pts)
    d = line_direction(line)
    t = pts @ d
    srt = np.argsort(t)
    idx, t, pts = idx[srt], t[srt], pts[srt]
    foot = line[:2] * line[2]
    verts = []
    if len(pieces) > 1:
        pieces = sorted(pieces, key=lambda p: float(np.mean(points[p[1]] @ d)))
    for pl, pi in pieces:
        pd = line_direction(pl)
        pf = pl[:2] * pl[2]
        tt = points[pi] @ pd
        lo, hi = pf + pd * tt.min(), pf + pd * tt.max()
        verts.extend((hi, lo) if float(hi @ d) < float(lo @ d) else (lo, hi))  # along the line
    rms = float(np.sqrt(np.mean((pts @ line[:2] - line[2]) ** 2)))
    spacing = median(np.diff(t)) if len(t) > 1 else 0.0
    return PlantingLine(id=-1, line=line, start=foot + d * t[0], end=foot + d * t[-1], plants=idx, rms=rms,
                        plant_spacing=spacing, vertices=np.array(verts))


def segments_from_labels(points: np.ndarray, labels: np.ndarray, n_labels: int, cfg: LineFitConfig,
                         scale: LineScale) -> list[tuple[np.ndarray, np.ndarray]]:
    """TLS line per label, without the plants farther than the line tolerance from it, split where
    consecutive plants are more than ``gap_spacings`` in-row spacings apart; pieces with fewer than
    ``min_line_plants`` plants are dropped.  Sets ``scale.spacing`` to the in-row spacing measured
    on the labels (median distance between consecutive plants).

    Returns ``[(line, plant indices ordered along it)]``."""
    tol = scale.tolerance
    # every label's TLS line at once (moments by label), the plants beyond the tolerance dropped, the
    # lines fitted again on the rest
    on = np.flatnonzero((labels >= 0) & (labels < n_labels))
    cnt = np.bincount(labels[on], minlength=n_labels)
    on = on[cnt[labels[on]] >= cfg.min_line_plants]
    line = _label_lines(points[on], labels[on], n_labels)
    lab = labels[on]
    # A plant is on a planting line only within the line tolerance of its axis (the smoothness
    # term may pull a stray point next to a line into its label).
    on = on[np.abs(points[on, 0] * line[lab, 0] + points[on, 1] * line[lab, 1] - line[lab, 2]) <= tol]
    cnt = np.bincount(labels[on], minlength=n_labels)
    on = on[cnt[labels[on]] >= cfg.min_line_plants]
    lab = labels[on]
    line = _label_lines(points[on], lab, n_labels)
    d = direction(line)
    t = points[on, 0] * d[lab, 0] + points[on, 1] * d[lab, 1]
    srt = np.lexsort((t, lab))
    on, lab, t = on[srt], lab[srt], t[srt]
    bounds = np.flatnonzero(np.diff(lab)) + 1
    fitted, steps = [], []
    for idx, tk in zip(np.split(on, bounds), np.split(t, bounds), strict=True):
        if idx.size:
            fitted.append((line[labels[idx[0]]], idx, tk))
            steps.append(np.diff(tk))
    if steps:
        allsteps = np.concatenate(steps)
        # in-row spacing: median step, ignoring gaps of several spacings
        if allsteps.size:
            med = median(allsteps)
            scale.spacing = median(allsteps[allsteps < 3.0 * med]) if med > 0 else scale.spacing
    gap = cfg.gap_spacings * scale.spacing
    out = []
    for line, idx, t in fitted:
        cuts = _gap_cuts(t, gap, cfg.line_gap, cfg.min_line_plants)
        for piece in np.split(idx, cuts):
            if len(piece) >= cfg.min_line_plants:
                out += _split_curved(points, tls_fit(points[piece])[0] if len(cuts) else line, piece, cfg)
    return out


CURVED_P = 0.01
"""Level of the F-test by which a straight piece's plants follow a parabola rather than its line
(:func:`_split_curved`)."""


def _split_curved(points: np.ndarray, line: np.ndarray, idx: np.ndarray, cfg: LineFitConfig,
                  depth: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    """A straight piece (``line``, plants ``idx``) over a curving row, as pieces that follow it: split
    in two at the vertex of the least-squares parabola of its plants' offsets while that parabola
    explains them significantly better than a line (an F-test of the nested models at
    :data:`CURVED_P`) and each half keeps ``4 x min_line_plants`` plants, at most ``depth`` times
    deep.  A chord of a curving row leaves it by its sagitta: on the ``long`` profile, whose 250 m
    rows wander by 1.5 m over 50 m, a 100 m piece ran 0.6-0.8 m off its row and overlapped the next
    piece 1 m apart sideways, which no chaining test joins; chords that meet end to end are chained
    across their turn (:func:`chain_segments`, :func:`_join_bends`).  Each half is a long piece
    (:func:`grow_segments` extends it along the line of its end plants, which follows the curve; a
    short piece extends along its own axis, and a short chord's axis leaves the curve beyond it)."""
    n = len(idx)
    if depth == 0 or n < 8 * cfg.min_line_plants:
        return [(line, idx)]
    p = points[idx]
    t, r, coef, rss_q = _parabola(p, line)
    rss_l = float(np.sum((r - np.polyval(np.polyfit(t, r, 1), t)) ** 2))
    if abs(coef[2]) < 1e-12 or rss_l - rss_q <= fdtri(1, n - 3, 1.0 - CURVED_P) * rss_q / (n - 3):
        return [(line, idx)]
    order = np.argsort(t, kind="stable")
    m = 4 * cfg.min_line_plants
    k = int(np.clip(np.searchsorted(t[order], -coef[1] / (2.0 * coef[2])), m, n - m))
    halves = (idx[order[:k]], idx[order[k:]])
    return [sg for h in halves for sg in _split_curved(points, tls_fit(points[h])[0], h, cfg, depth - 1)]


def _gap_cuts(t: np.ndarray, gap: float, line_gap: float, min_plants: int) -> np.ndarray:
    """Where to split plants at sorted positions ``t`` along one line: at steps longer than ``gap``,
    but not where a piece of fewer than ``min_plants`` would result and the step is at most
    ``line_gap`` (a gap the chaining bridges without neighbours to compare with): a sparse line,
    seen a few plants at a time, stays one piece instead of pieces too short to keep."""
    cuts = list(np.flatnonzero(np.diff(t) > gap) + 1)
    while True:
        bounds = [0, *cuts, len(t)]
        short = [k for k in range(len(bounds) - 1) if bounds[k + 1] - bounds[k] < min_plants]
        # the short pieces' cuts that may go, narrowest step first
        free = sorted({c for k in short for c in (bounds[k], bounds[k + 1]) if c in cuts
                       and t[c] - t[c - 1] <= line_gap}, key=lambda c: t[c] - t[c - 1])
        if not free:
            return np.array(cuts, dtype=np.int64)
        cuts.remove(free[0])


def _label_lines(points: np.ndarray, labels: np.ndarray, n_labels: int) -> np.ndarray:
    """(n_labels, 3) total-least-squares line of the ``points`` of each label (:func:`tls_fit`, by
    moments summed per label; a label without points gets a zero row)."""
    cnt = np.maximum(np.bincount(labels, minlength=n_labels), 1)
    c = np.column_stack([np.bincount(labels, points[:, k], minlength=n_labels) / cnt for k in (0, 1)])
    x, y = points[:, 0] - c[labels, 0], points[:, 1] - c[labels, 1]
    sxy = np.bincount(labels, x * y, minlength=n_labels)
    diff = np.bincount(labels, x * x, minlength=n_labels) - np.bincount(labels, y * y, minlength=n_labels)
    theta = 0.5 * np.arctan2(2.0 * sxy, diff)
    n = np.column_stack([-np.sin(theta), np.cos(theta)])
    return canonical(np.column_stack([n, np.einsum("ij,ij->i", n, c)]))


def _remapped(labels: np.ndarray, remap: np.ndarray) -> np.ndarray:
    """Labels carried into the kept hypotheses' numbering (``remap[old] = new``, -1 = dropped); -1
    stays -1.  Every hypothesis may have been dropped (a map without any line: ``remap`` empty)."""
    out = np.full(len(labels), -1, dtype=np.int64)
    on = labels >= 0
    out[on] = remap[labels[on]]
    return out


def _initial_primal(problem, labels: np.ndarray, held: np.ndarray | None = None) -> np.ndarray:
    """One-hot primal on each point's previous label when it is among its candidates, else nearest;
    ``held`` points with label -1 start (and stay) on the outlier label."""
    n, s = problem.shape
    u = np.zeros((n, s))
    hit = problem.slot_label == labels[:, None]
    hit &= labels[:, None] >= 0
    has = hit.any(axis=1)
    nearest = np.argmin(np.where(problem.valid, problem.costs, np.inf), axis=1)
    if held is not None:
        nearest = np.where(held & (labels < 0), s - 1, nearest)
    u[np.arange(n), np.where(has, np.argmax(hit, axis=1), nearest)] = 1.0
    return u


def _warm_block(points, hyp, ext, margin, lab0, seed, fresh, graph, outlier_cost, hops):
    """The block of a warm start's block-coordinate step (:mod:`osiris_ros.reasoning.coral`): the
    ``seed`` plants (new, or whose piece is gone) and the unexplained inliers of fresh hypotheses
    (mask ``fresh`` over ``hyp``), grown by ``hops`` steps of the kNN graph, are free; their other
    graph neighbours are held on their previous label.  A label that a plant outside the free set
    holds has its cost paid (beta 0).  Returns ``(sub indices, free mask over sub, per-label beta
    factor, sub graph)``, or None when the block would hold most plants (then the whole problem is
    solved)."""
    from .coral import NeighbourGraph

    n = len(points)
    seed = seed.copy()
    if fresh.any():
        off = np.flatnonzero(lab0 < 0)  # only plants on no line become seeds this way
        seed[off] |= local_distances(points[off], hyp[fresh], ext[fresh], margin).min(axis=1) < outlier_cost
    if not graph.i.size or seed.sum() > 0.3 * n:
        return None
    adj = sp.csr_matrix((np.ones(2 * len(graph.i)), (np.r_[graph.i, graph.j], np.r_[graph.j, graph.i])),
                        shape=(n, n))
    free = seed.copy()
    for _ in range(hops):
        free |= (adj @ free.astype(np.float64)) > 0
    ring = ((adj @ free.astype(np.float64)) > 0) & ~free
    if free.sum() > 0.5 * n:
        return None
    sub = np.flatnonzero(free | ring)
    pos = np.full(n, -1, dtype=np.int64)
    pos[sub] = np.arange(len(sub))
    e = (pos[graph.i] >= 0) & (pos[graph.j] >= 0) & (free[graph.i] | free[graph.j])
    sub_graph = NeighbourGraph(pos[graph.i[e]], pos[graph.j[e]], graph.w[e])
    paid = np.zeros(len(hyp), dtype=bool)
    held = lab0[~free]
    paid[held[held >= 0]] = True
    return sub, free[sub], np.where(paid, 0.0, 1.0), sub_graph


def _changed_points(a: np.ndarray, b: np.ndarray) -> int:
    """Points whose grouping differs between two labelings (label values may differ): each label of
    one is matched to the label of the other it shares most points with, both ways (a line found
    among plants that were on no line, or a line cut in two, changes the points of the new group
    although each new label maps into one old one)."""
    return max(_unmatched_points(a, b), _unmatched_points(b, a))


def _unmatched_points(a: np.ndarray, b: np.ndarray) -> int:
    """Points of ``a``'s labels outside the label of ``b`` each shares most points with."""
    if len(a) == 0:
        return 0
    a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
    lo_b = int(b.min())
    key, count = np.unique((a - int(a.min())) * (int(b.max()) - lo_b + 1) + (b - lo_b), return_counts=True)
    # keys sorted by label of a first: the largest count of each label of a
    la = key // (int(b.max()) - lo_b + 1)
    first = np.flatnonzero(np.r_[True, la[1:] != la[:-1]])
    return int(len(a) - np.maximum.reduceat(count, first).sum())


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


def finish_fit(lines, labels, keys, previous, rounds, iterations, energy, cfg, scale=None) -> LineFitResult:
    """The result of a line fit: line ids matched to ``previous`` lines (new ids from its next_id)."""
    old = previous.lines if previous is not None else []
    next_id = previous.next_id if previous is not None else 0
    tol = scale.tolerance if scale is not None else cfg.tolerance_min
    match = match_lines(lines, old, np.radians(cfg.match_angle_deg), max(2.0 * tol, 0.3))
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
                         segment_of_point=np.full(len(keys), -1, dtype=np.int64), scale=scale)
    return LineFitResult(lines=lines, labels=labels, state=state, rounds=rounds, iterations=iterations,
                         energy=energy)
