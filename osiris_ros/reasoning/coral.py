"""CORAL: convex relaxation of multi-model fitting, solved by a first-order primal-dual method.

Amayo, Pinies, Paz, Newman, "Geometric Multi-Model Fitting with a Convex Relaxation Algorithm",
CVPR 2018; used by Osiris (paper III-E, Eq. 1) to fit planting lines to plant positions.

Relaxed energy over per-point label weights ``u_i`` on the probability simplex (labels are the line
hypotheses plus one outlier label with a constant cost)::

    E(u) = sum_i sum_l rho_il u_il                                  (data: point-to-line distance)
         + lam * sum_(i,j) w_ij || u_i - u_j ||_2                   (isotropic TV on a kNN graph)
         + beta * sum_l max_i u_il                                  (label cost, L-infinity per label)

Saddle-point form ``min_u max_(p,q) <rho,u> + <p, K u> + <q, u> - i_P(p) - i_Q(q) + i_simplex(u)``
with ``K = lam W D`` (D the edge incidence), ``P = {||p_e||_2 <= 1}`` per edge (isotropic over labels)
and ``Q = {||q_l||_1 <= beta}`` per label (the dual of the L-infinity norm, so its prox by Moreau is
the projection onto the L1 ball).  Iterations follow Chambolle & Pock (2011) with the diagonal
preconditioning of Pock & Chambolle (ICCV 2011): dual ascent + projections, primal descent + simplex
projection, over-relaxation ``u_bar = 2 u - u_old``.  The primal-dual gap ``E(u) - D(p, q)`` with
``D(p, q) = sum_i min_l (rho + K^T p + q)_il`` certifies the distance to the optimum and stops the loop.

Each point only carries its ``candidates`` nearest hypotheses (within ``gate``) plus the outlier
label: the relaxation is solved over that sparse label support (weights of the other labels are 0),
which keeps the cost linear in the number of points for farms with hundreds of lines.

A problem may hold ``fixed`` points (their weights stay at the initial primal) and a label cost per
label: a block-coordinate step of the same energy, minimised over the free points with the rest of
the plants held (their TV edges to the free points kept; a label a held plant uses has its cost
already paid, beta 0).  A warm start solves only the block around the new plants this way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .geometry import median

_INVALID = -1e9  # value given to padded slots before the simplex projection (never in the support)


@dataclass
class CoralConfig:
    """Parameters of the relaxation and its solver (units: metres of point-to-line residual)."""

    lam: float = 0.2
    """lambda: smoothness weight of the kNN total variation."""
    beta: float = 1.0
    """beta: cost of using one line model (compactness)."""
    outlier_cost: float = 0.3
    """Constant data cost of the outlier label; also the distance beyond which a plant is clutter."""
    neighbours: int = 6
    """k of the k-nearest-neighbour graph of the smoothness term."""
    candidates: int = 4
    """Hypotheses kept per point (its nearest ones); the outlier label is always kept."""
    gate: float = 3.0
    """Only hypotheses closer than ``gate * outlier_cost`` are candidates of a point."""
    max_iterations: int = 3000
    tolerance: float = 1e-3
    """Stop when the primal-dual gap is below ``tolerance * |E|``."""
    check_every: int = 10


@dataclass
class NeighbourGraph:
    """Undirected kNN graph: edges ``i < j`` with weights decreasing with distance."""

    i: np.ndarray
    j: np.ndarray
    w: np.ndarray
    nearest: float = 0.0
    """Median distance from a point to its nearest neighbour (0 for a graph without edges)."""


def knn_graph(points: np.ndarray, k: int, tree: cKDTree | None = None) -> NeighbourGraph:
    """Symmetric k-nearest-neighbour graph of 2D ``points`` (deduplicated ``i < j`` edges; ``tree``: a
    kd-tree of ``points`` already built).

    Weights ``w = exp(-d^2 / (2 s^2))`` with ``s`` the median nearest-neighbour distance, so the weight
    falls with distance on the scale of the planting density (farm independent)."""
    n = len(points)
    if n < 2 or k < 1:
        empty = np.zeros(0, dtype=np.int64)
        return NeighbourGraph(empty, empty.copy(), np.zeros(0))
    kk = min(k, n - 1)
    dist, idx = (tree if tree is not None else cKDTree(points)).query(points, k=kk + 1)
    dist, idx = dist[:, 1:], idx[:, 1:]
    a = np.repeat(np.arange(n), kk)
    b = idx.ravel()
    d = dist.ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * n + hi
    _, first = np.unique(key, return_index=True)
    lo, hi, d = lo[first], hi[first], d[first]
    nearest = median(dist[:, 0])
    s = max(nearest, 1e-6)
    return NeighbourGraph(lo.astype(np.int64), hi.astype(np.int64), np.exp(-0.5 * (d / s) ** 2), nearest)


@dataclass
class CoralProblem:
    """One instance of the relaxation over a sparse label support.

    ``slot_label[i, s]`` is the global label of slot ``s`` of point ``i`` (``-1`` = unused slot); the
    last slot of every point is the outlier label ``n_labels``.  ``costs`` holds rho for every slot."""

    costs: np.ndarray
    slot_label: np.ndarray
    n_labels: int
    graph: NeighbourGraph
    lam: float
    beta: float | np.ndarray
    """Label cost: one value, or one per label (0 = already paid by plants outside the problem)."""
    fixed: np.ndarray | None = None
    """(N,) points whose weights are held at the initial primal (block-coordinate step)."""

    def __post_init__(self) -> None:
        n, s = self.costs.shape
        self.beta_l = np.broadcast_to(np.asarray(self.beta, float), (self.n_labels,)).copy()
        if np.any(self.beta_l < 0):
            raise ValueError("CORAL label cost beta must be >= 0")
        self.fixed_mask = np.zeros(n, bool) if self.fixed is None else np.asarray(self.fixed, bool)
        self.valid = self.slot_label >= 0
        flat_label = self.slot_label.ravel()
        cols = np.flatnonzero(self.valid.ravel())
        # Smoothness operator K = lam * W * D: one row per (edge, label present at either end).
        g = self.graph
        e_idx = np.arange(len(g.i))
        ends = []
        for pts, sign in ((g.i, -1.0), (g.j, 1.0)):
            slot_cols = pts[:, None] * s + np.arange(s)[None, :]
            ok = self.valid[pts]
            ends.append((np.broadcast_to(e_idx[:, None], ok.shape)[ok], slot_cols[ok],
                         np.full(int(ok.sum()), sign)))
        e_all = np.concatenate([ends[0][0], ends[1][0]])
        c_all = np.concatenate([ends[0][1], ends[1][1]])
        sign_all = np.concatenate([ends[0][2], ends[1][2]])
        key = e_all * (self.n_labels + 1) + flat_label[c_all]
        ukey, row = np.unique(key, return_inverse=True)
        self.row_edge = ukey // (self.n_labels + 1)
        self.n_edges = len(g.i)
        vals = self.lam * g.w[e_all] * sign_all
        self.K = sp.csr_matrix((vals, (row, c_all)), shape=(len(ukey), n * s))
        self.KT = self.K.T.tocsr()
        # Preconditioners (Pock & Chambolle 2011, alpha = 1).
        abs_k = abs(self.K)
        # One step per edge (the largest row sum of the edge): the dual prox is a projection onto a
        # ball per edge, which stays exact only when the metric is uniform over the edge's rows.
        row_sum = np.asarray(abs_k.sum(axis=1)).ravel()
        edge_max = np.zeros(self.n_edges)
        np.maximum.at(edge_max, self.row_edge, row_sum)
        self.sigma_p = 1.0 / np.maximum(edge_max[self.row_edge], 1e-12)
        col_sum = np.asarray(abs_k.sum(axis=0)).ravel().reshape(n, s).max(axis=1)
        self.tau = np.where(self.fixed_mask, 0.0, 1.0 / (col_sum + 1.0))
        # Label-cost entries: valid, non-outlier slots, grouped by label.
        lab = self.valid.copy()
        lab[:, -1] = False
        self.lab_cols = np.flatnonzero(lab.ravel())
        self.lab_group = flat_label[self.lab_cols]
        self.cols = cols

    @property
    def shape(self) -> tuple[int, int]:
        return self.costs.shape

    def energy(self, u: np.ndarray) -> float:
        """Relaxed energy E(u) of Eq. 1 (u must be on the simplex over valid slots)."""
        data = float(np.sum(np.where(self.valid, self.costs, 0.0) * u))
        ku = self.K @ u.ravel()
        tv = float(np.sum(np.sqrt(np.bincount(self.row_edge, ku * ku, minlength=self.n_edges))))
        lab = 0.0
        if self.lab_cols.size:
            mx = np.zeros(self.n_labels)
            np.maximum.at(mx, self.lab_group, u.ravel()[self.lab_cols])
            lab = float(np.sum(self.beta_l * mx))
        return data + tv + lab

    def dual_energy(self, p: np.ndarray, q: np.ndarray, u_fixed: np.ndarray | None = None,
                    g: np.ndarray | None = None) -> float:
        """Dual objective D(p, q) = sum_i min_l (rho + K^T p + q)_il for feasible p, q (a fixed
        point's term is its value at its held weights ``u_fixed``; ``g``: that sum, if known)."""
        if g is None:
            g = self.costs + (self.KT @ p).reshape(self.shape) + q
        d = np.min(np.where(self.valid, g, np.inf), axis=1)
        if u_fixed is not None and self.fixed_mask.any():
            f = self.fixed_mask
            d[f] = np.sum(np.where(self.valid[f], g[f], 0.0) * u_fixed[f], axis=1)
        return float(np.sum(d))


@dataclass
class CoralSolution:
    u: np.ndarray
    """(N, S) relaxed label weights per slot."""
    p: np.ndarray
    q: np.ndarray
    labels: np.ndarray
    """(N,) argmax global label per point; ``-1`` for the outlier label."""
    energy: float
    gap: float
    iterations: int


def project_simplex_rows(v: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Euclidean projection of each row of ``v`` onto the simplex over its ``valid`` entries
    (sort-based algorithm of Held et al. / Duchi et al. 2008), vectorised over rows.  The few slots
    of a row (a point's candidates + the outlier) are sorted by a compare-exchange network over the
    columns (``s (s - 1) / 2`` elementwise max / min: ~3x faster than ``np.sort`` along rows of 5)."""
    v = np.where(valid, v, _INVALID)
    s = v.shape[1]
    if s > 8:  # a wide label support: the network's s^2 / 2 passes cost more than a sort
        srt = -np.sort(-v, axis=1)
        col = [srt[:, k] for k in range(s)]
    else:
        col = [np.ascontiguousarray(v[:, k]) for k in range(s)]
        for i in range(s - 1):  # bubble network: after pass i the i-th largest is in place
            for k in range(s - 1 - i):
                col[k], col[k + 1] = np.maximum(col[k], col[k + 1]), np.minimum(col[k], col[k + 1])
    # theta from the largest k with sorted[k] > (cumsum[k] - 1) / (k + 1) (those k form a prefix)
    css = col[0] - 1.0
    theta = css
    for k in range(1, s):
        css = css + col[k]
        t = css / (k + 1)
        theta = np.where(col[k] > t, t, theta)
    return np.maximum(v - theta[:, None], 0.0)


def project_l1_groups(v: np.ndarray, group: np.ndarray, radius: float | np.ndarray,
                      n_groups: int | None = None) -> np.ndarray:
    """Project each group of entries of ``v`` (``group`` ids) onto the L1 ball of ``radius`` (one
    value, or one per group; radius 0 projects onto 0).

    Michelot's finite algorithm (1986), vectorised over groups: the soft threshold
    ``theta = (sum_{|v| > theta} |v| - radius) / #{|v| > theta}`` is iterated from below until no
    group changes; ``theta`` increases monotonically to the exact value."""
    if v.size == 0:
        return v
    m = int(group.max()) + 1 if n_groups is None else n_groups
    rad = np.broadcast_to(np.asarray(radius, float), (m,))
    a = np.abs(v)
    total = np.bincount(group, a, minlength=m)
    over = total > rad
    if not np.any(over):
        return v
    out = np.where((rad <= 0)[group], 0.0, v)
    # only the groups outside a ball of radius > 0 move: the iterations run over their entries alone
    sel = np.flatnonzero((over & (rad > 0))[group])
    if not sel.size:
        return out
    gs, av = group[sel], a[sel]
    g_act, a_act = gs, av  # the entries still above theta (an entry once below stays below)
    theta = np.zeros(m)
    for _ in range(sel.size + 1):
        cnt = np.bincount(g_act, minlength=m)
        ssum = np.bincount(g_act, a_act, minlength=m)
        theta = np.maximum((ssum - rad) / np.maximum(cnt, 1), 0.0)
        still = a_act > theta[g_act]
        if still.all():
            break
        g_act, a_act = g_act[still], a_act[still]
    out[sel] = np.sign(v[sel]) * np.maximum(av - theta[gs], 0.0)
    return out


def solve(problem: CoralProblem, config: CoralConfig, u0: np.ndarray | None = None,
          p0: np.ndarray | None = None, q0: np.ndarray | None = None) -> CoralSolution:
    """Minimise the relaxed energy by preconditioned primal-dual iterations.

    ``u0, p0, q0`` warm-start the primal and dual variables (shapes of ``problem``); by default u
    starts at the nearest candidate of each point and the duals at zero."""
    n, s = problem.shape
    valid = problem.valid
    if u0 is None:
        u = np.zeros((n, s))
        best = np.argmin(np.where(valid, problem.costs, np.inf), axis=1)
        u[np.arange(n), best] = 1.0
    else:
        u = project_simplex_rows(np.asarray(u0, float), valid)
    p = np.zeros(problem.K.shape[0]) if p0 is None else _project_ball(problem, np.asarray(p0, float))
    q = np.zeros(n * s) if q0 is None else np.asarray(q0, float).ravel().copy()
    if q0 is not None:
        q[problem.lab_cols] = project_l1_groups(q[problem.lab_cols], problem.lab_group, problem.beta_l,
                                                 problem.n_labels)
    mask_other = np.ones(n * s, dtype=bool)
    mask_other[problem.lab_cols] = False
    q[mask_other] = 0.0
    u_bar = u.copy()
    tau = problem.tau[:, None]
    # a label of cost 0 (paid by held plants) projects its duals onto 0 every step: they stay 0
    paying = problem.beta_l[problem.lab_group] > 0
    lab_cols, lab_group = problem.lab_cols[paying], problem.lab_group[paying]
    costs = problem.costs.ravel()
    free = np.flatnonzero(~problem.fixed_mask) if problem.fixed_mask.any() else None
    if free is not None:
        tau_free, valid_free = tau[free], valid[free]
    energy = problem.energy(u)
    gap = np.inf
    it = 0
    for it in range(1, config.max_iterations + 1):
        ub = u_bar.ravel()
        step = problem.K @ ub
        step *= problem.sigma_p
        step += p
        p = _project_ball(problem, step)
        if lab_cols.size:
            q[lab_cols] = project_l1_groups(q[lab_cols] + ub[lab_cols], lab_group, problem.beta_l,
                                            problem.n_labels)
        grad = problem.KT @ p  # rho + K^T p + q, summed in place
        grad += costs
        grad += q
        grad = grad.reshape(n, s)
        u_old = u
        if free is None:
            v = tau * grad
            u = project_simplex_rows(np.subtract(u, v, out=v), valid)
        else:  # held points keep their weights (tau 0): only the free rows move
            v = tau_free * grad[free]
            u = u.copy()
            u[free] = project_simplex_rows(np.subtract(u_old[free], v, out=v), valid_free)
        u_bar = u * 2.0
        u_bar -= u_old
        if it % config.check_every == 0 or it == config.max_iterations:
            energy = problem.energy(u)
            gap = energy - problem.dual_energy(p, q.reshape(n, s), u, g=grad)  # grad: rho + K^T p + q
            if gap <= config.tolerance * max(abs(energy), 1e-9):
                break
    best = np.argmax(u, axis=1)
    labels = problem.slot_label[np.arange(n), best]
    labels = np.where(labels == problem.n_labels, -1, labels)
    return CoralSolution(u=u, p=p, q=q.reshape(n, s), labels=labels, energy=energy, gap=float(gap),
                         iterations=it)


def _project_ball(problem: CoralProblem, p: np.ndarray) -> np.ndarray:
    """Project the smoothness dual onto the unit L2 ball of each edge (isotropic over labels)."""
    norm = np.sqrt(np.bincount(problem.row_edge, np.square(p), minlength=problem.n_edges))
    return p / np.maximum(norm, 1.0, out=norm)[problem.row_edge]


def build_problem(points: np.ndarray, lines: np.ndarray, config: CoralConfig,
                  graph: NeighbourGraph | None = None, extents: np.ndarray | None = None,
                  margin: float = 0.0, beta: np.ndarray | None = None,
                  fixed: np.ndarray | None = None) -> CoralProblem:
    """Relaxation instance for 2D ``points`` and normal-form ``lines`` (L, 3).

    rho is the orthogonal point-to-line distance; each point keeps its ``config.candidates``
    nearest hypotheses closer than ``config.gate * config.outlier_cost`` plus the outlier label.
    With ``extents`` ((L, 2) supports along the lines) a hypothesis is a segment: points farther
    than ``margin`` beyond its ends are not among its candidates (a straight piece of a bending row
    does not claim the plants where the row has bent away).  ``beta`` (L,) overrides the label cost
    per line and ``fixed`` (N,) holds points at their initial weights (:class:`CoralProblem`)."""
    from .geometry import local_distances

    n = len(points)
    n_lines = len(lines)
    k = min(config.candidates, n_lines)
    s = k + 1
    slot_label = np.full((n, s), -1, dtype=np.int64)
    costs = np.zeros((n, s))
    if k:
        pt, line, dist, rank = _nearest_within(local_distances(points, lines, extents, margin),
                                               config.gate * config.outlier_cost)
        keep = rank < k
        slot_label[pt[keep], rank[keep]] = line[keep]
        costs[pt[keep], rank[keep]] = dist[keep]
    slot_label[:, -1] = n_lines
    costs[:, -1] = config.outlier_cost
    if graph is None:
        graph = knn_graph(points, config.neighbours)
    return CoralProblem(costs=costs, slot_label=slot_label, n_labels=n_lines, graph=graph,
                        lam=config.lam, beta=config.beta if beta is None else beta, fixed=fixed)


def _nearest_within(d: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The entries of the (N, L) distances ``d`` within ``gate``, each point's nearest first: ``(point,
    line, distance, rank of the line among the point's)``.  A point has a few lines within the gate
    among many hypotheses, so this sorts those few (a partition of every row costs ~10x more)."""
    pt, line = np.nonzero(d <= gate)
    dist = d[pt, line]
    order = np.lexsort((dist, pt))
    pt, line, dist = pt[order], line[order], dist[order]
    rank = np.arange(len(pt)) - np.searchsorted(pt, pt)
    return pt, line, dist, rank


def discrete_energy(problem: CoralProblem, labels: np.ndarray) -> float:
    """Eq. 1 at a labelling (global label per point, -1 = outlier; each point's label among its
    slots): data cost + lam w sqrt(2) per kNN edge between two labels + beta per label used."""
    n = problem.shape[0]
    slot = _label_slots(problem, labels)
    data = float(problem.costs[np.arange(n), slot].sum())
    g = problem.graph
    lab = np.where(labels < 0, problem.n_labels, labels)
    tv = float(np.sum(problem.lam * np.sqrt(2.0) * g.w[lab[g.i] != lab[g.j]]))
    used = np.unique(lab[lab < problem.n_labels])
    return data + tv + float(problem.beta_l[used].sum())


def _label_slots(problem: CoralProblem, labels: np.ndarray) -> np.ndarray:
    """(N,) slot of each point's global label (-1 = the outlier slot, the last one)."""
    lab = np.where(labels < 0, problem.n_labels, labels)
    hit = problem.slot_label == lab[:, None]
    if not hit.any(axis=1).all():
        raise ValueError("a label outside its point's candidate slots")
    return np.argmax(hit, axis=1)


def round_outliers(problem: CoralProblem, sol: CoralSolution, min_points: int = 1,
                   passes: int = 3) -> np.ndarray:
    """Labels from the relaxed solution that do not lose a line the relaxation holds fractionally.

    The argmax of the relaxed weights sends a point to the outlier label whenever its weight is
    shared (a few hypotheses through one planting line share its weight; the relaxation pays a
    label's cost at its largest weight, so a line held at 0.45 everywhere costs 0.45 beta): a whole
    line the discrete energy prefers can come out as clutter.  Here, for each label, the points the
    argmax calls outliers but whose largest line weight is on that label (and within the outlier
    cost of it) move to it together when that lowers Eq. 1 at the labelling (:func:`discrete_energy`:
    their data costs, their kNN edges, the label's cost if it was unused); the labels are visited
    by the energy they save, the best first, and again while any moves.  Only groups of at least
    ``min_points`` move (a line's fewest plants: a lost line, not a stray point or two beside a
    line, whose kNN edges to it can make Eq. 1 prefer it there although it is clutter).  Held
    (``fixed``) points keep their labels.  Returns the (N,) labels (-1 = outlier)."""
    labels = sol.labels.copy()
    n, s = problem.shape
    if problem.n_labels == 0 or n == 0:
        return labels
    u = np.where(problem.valid[:, :-1], sol.u[:, :-1], -1.0)
    best = np.argmax(u, axis=1)
    cand_label = problem.slot_label[np.arange(n), best]
    ok = (labels < 0) & ~problem.fixed_mask & (u[np.arange(n), best] > 0.0) & (cand_label >= 0)
    ok &= problem.costs[np.arange(n), best] < problem.costs[:, -1]
    if not ok.any():
        return labels
    g = problem.graph
    c_edge = problem.lam * np.sqrt(2.0) * g.w
    adj = sp.csr_matrix((np.r_[c_edge, c_edge], (np.r_[g.i, g.j], np.r_[g.j, g.i])), shape=(n, n))
    gain = problem.costs[np.arange(n), best] - problem.costs[:, -1]  # < 0 where ok
    groups = {int(lb): np.flatnonzero(ok & (cand_label == lb)) for lb in np.unique(cand_label[ok])}

    def delta(lb: int, idx: np.ndarray) -> float:
        lab = np.where(labels < 0, problem.n_labels, labels)
        sub = adj[idx]
        nb_lab = lab[sub.indices]
        w = sub.data
        inside = np.isin(sub.indices, idx)
        # an edge inside the moved set: both ends outlier before and lb after, no change
        before = np.sum(w[(nb_lab != problem.n_labels) & ~inside])
        after = np.sum(w[(nb_lab != lb) & ~inside])
        paid = np.any(labels == lb)
        return float(gain[idx].sum() + after - before + (0.0 if paid else problem.beta_l[lb]))

    for _ in range(passes):
        moved = False
        order = sorted(groups, key=lambda lb: delta(lb, groups[lb]))
        for lb in order:
            idx = groups[lb][labels[groups[lb]] < 0]
            if idx.size >= min_points and delta(lb, idx) < 0.0:
                labels[idx] = lb
                moved = True
        if not moved:
            break
        groups = {lb: idx[labels[idx] < 0] for lb, idx in groups.items()}
        groups = {lb: idx for lb, idx in groups.items() if idx.size}
    return labels
