"""Exact reference solution of the CORAL relaxation with cvxpy (a conic solver, default CLARABEL).

Same problem as :class:`osiris_ros.reasoning.coral.CoralProblem` (same sparse label support):
minimise ``<rho, u> + sum_e ||(K u)_e||_2 + beta * sum_l t_l`` subject to ``u >= 0``, ``sum_l u_il = 1``
and ``u_il <= t_l``.  Used by the tests (primal-dual within 1 % of this optimum) and the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from .coral import CoralProblem


@dataclass
class ReferenceSolution:
    u: np.ndarray
    """(N, S) optimal label weights per slot (0 on unused slots)."""
    energy: float
    status: str


def solve_reference(problem: CoralProblem, solver: str = "CLARABEL",
                    u_fixed: np.ndarray | None = None) -> ReferenceSolution:
    """Solve ``problem`` to optimality with cvxpy; the isotropic TV makes it a second-order cone program.
    The problem's fixed points are held at their weights in ``u_fixed`` ((N, S), needed if any)."""
    n, s = problem.shape
    cols = problem.cols
    m = len(cols)
    col_of = np.full(n * s, -1, dtype=np.int64)
    col_of[cols] = np.arange(m)
    x = cp.Variable(m, nonneg=True)
    point_of = cols // s
    simplex = sp.csr_matrix((np.ones(m), (point_of, np.arange(m))), shape=(n, m))
    constraints = [simplex @ x == 1]
    if problem.fixed_mask.any():
        if u_fixed is None:
            raise ValueError("u_fixed: the problem holds fixed points; their weights are needed")
        held = np.flatnonzero(problem.fixed_mask[point_of])
        constraints.append(x[held] == np.asarray(u_fixed, float).ravel()[cols[held]])
    objective = problem.costs.ravel()[cols] @ x
    kk = problem.K[:, cols].tocoo()
    if kk.nnz:
        # Pad the rows of each edge to a fixed width so the per-edge norms become one axis-wise norm.
        edge = problem.row_edge
        first = np.r_[0, np.flatnonzero(np.diff(edge)) + 1]
        width = int(np.max(np.diff(np.r_[first, len(edge)])))
        slot = np.arange(len(edge)) - np.repeat(first, np.diff(np.r_[first, len(edge)]))
        edges_used, edge_dense = np.unique(edge, return_inverse=True)
        padded_row = edge_dense * width + slot
        g = sp.csr_matrix((kk.data, (padded_row[kk.row], kk.col)), shape=(len(edges_used) * width, m))
        z = cp.reshape(g @ x, (len(edges_used), width), order="C")
        objective = objective + cp.sum(cp.norm(z, 2, axis=1))
    if problem.lab_cols.size:
        t = cp.Variable(problem.n_labels, nonneg=True)
        sel = sp.csr_matrix((np.ones(problem.lab_cols.size), (np.arange(problem.lab_cols.size),
                                                              col_of[problem.lab_cols])),
                            shape=(problem.lab_cols.size, m))
        constraints.append(sel @ x <= t[problem.lab_group])
        objective = objective + problem.beta_l @ t
    prob = cp.Problem(cp.Minimize(objective), constraints)
    prob.solve(solver=solver)
    if x.value is None:
        raise RuntimeError(f"cvxpy reference ({solver}) failed: status {prob.status}")
    u = np.zeros(n * s)
    u[cols] = np.clip(x.value, 0.0, None)
    u = u.reshape(n, s)
    u /= u.sum(axis=1, keepdims=True)
    return ReferenceSolution(u=u, energy=problem.energy(u), status=str(prob.status))
