"""CORAL relaxation: projections, primal-dual vs the cvxpy optimum, line fitting and warm start."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from osiris_ros.reasoning import coral
from osiris_ros.reasoning.coral_reference import solve_reference
from osiris_ros.reasoning.geometry import direction, local_distances
from osiris_ros.reasoning.hypotheses import sample_nearby_pairs
from osiris_ros.reasoning.lines import LineFitConfig, fit_lines


def grid_farm(rng, n_lines=6, per_line=50, spacing=2.5, step=1.0, angle=0.3, noise=0.1, drop=0.1,
              clutter=0.05):
    """Straight planting lines (rotated by ``angle``), dropped plants, noise and uniform clutter.
    Returns (points (N, 2), true line per point (-1 = clutter))."""
    pts, lab = [], []
    for k in range(n_lines):
        x = np.arange(per_line) * step
        pts.append(np.column_stack([x, np.full(per_line, k * spacing)]))
        lab += [k] * per_line
    p, lab = np.vstack(pts), np.array(lab)
    c, s = np.cos(angle), np.sin(angle)
    p = p @ np.array([[c, s], [-s, c]])
    keep = rng.random(len(p)) >= drop
    p, lab = p[keep] + rng.normal(0, noise, (int(keep.sum()), 2)), lab[keep]
    n_c = int(clutter * len(p))
    cl = rng.uniform(p.min(axis=0), p.max(axis=0), (n_c, 2))
    return np.vstack([p, cl]), np.r_[lab, -np.ones(n_c, dtype=int)]


def test_simplex_projection_is_euclidean_projection():
    rng = np.random.default_rng(0)
    v = rng.normal(0, 1, (40, 5))
    valid = rng.random((40, 5)) > 0.3
    valid[:, -1] = True
    u = coral.project_simplex_rows(v, valid)
    for i in range(0, 40, 7):
        x = cp.Variable(int(valid[i].sum()))
        cp.Problem(cp.Minimize(cp.sum_squares(x - v[i, valid[i]])), [x >= 0, cp.sum(x) == 1]).solve()
        np.testing.assert_allclose(u[i, valid[i]], x.value, atol=1e-5)
        assert np.all(u[i, ~valid[i]] == 0)


def test_grouped_l1_ball_projection():
    rng = np.random.default_rng(1)
    g = rng.integers(0, 6, 80)
    v = rng.normal(0, 1, 80)
    out = coral.project_l1_groups(v, g, 1.5)
    for k in range(6):
        x = cp.Variable(int((g == k).sum()))
        cp.Problem(cp.Minimize(cp.sum_squares(x - v[g == k])), [cp.norm1(x) <= 1.5]).solve()
        np.testing.assert_allclose(out[g == k], x.value, atol=1e-5)


def test_candidates_are_each_plants_nearest_hypotheses_within_the_gate():
    """build_problem's slots against a sort of every plant's distances to every hypothesis segment."""
    rng = np.random.default_rng(4)
    pts, _ = grid_farm(rng)
    hyp, mid = sample_nearby_pairs(pts, rng.choice(len(pts), 40, replace=False), rng, 3)
    t_mid = np.einsum("ij,ij->i", mid, direction(hyp))
    ext = np.column_stack([t_mid - 5.0, t_mid + 5.0])  # segments 10 m long about their samples
    cfg = coral.CoralConfig(candidates=4)
    prob = coral.build_problem(pts, hyp, cfg, extents=ext, margin=1.0)
    d = local_distances(pts, hyp, ext, 1.0)
    gate = cfg.gate * cfg.outlier_cost
    for i in range(len(pts)):
        order = np.argsort(d[i], kind="stable")
        want = [int(k) for k in order[:4] if d[i, k] <= gate]
        got = prob.slot_label[i, :4]
        assert list(got[got >= 0]) == want and np.all(got[len(want):] == -1)
        np.testing.assert_array_equal(prob.costs[i, :len(want)], d[i, want])
        assert prob.slot_label[i, -1] == len(hyp) and prob.costs[i, -1] == cfg.outlier_cost
    assert 0 < np.mean(prob.slot_label[:, 1] >= 0) < 1  # plants with one and with several candidates


@pytest.mark.parametrize("seed,candidates", [(0, 20), (1, 20), (2, 4)])
def test_primal_dual_reaches_cvxpy_optimum(seed, candidates):
    """Instances of ~300 plants and 20 hypotheses (full label support, and pruned to 4 per plant)."""
    rng = np.random.default_rng(seed)
    pts, _ = grid_farm(rng)
    hyp, _ = sample_nearby_pairs(pts, rng.choice(len(pts), 20, replace=False), rng, 3)
    cfg = coral.CoralConfig(candidates=candidates)
    prob = coral.build_problem(pts, hyp, cfg)
    pd = coral.solve(prob, cfg)
    ref = solve_reference(prob)
    assert ref.status == "optimal"
    assert len(pts) >= 250 and prob.n_labels == len(hyp) <= 20
    assert abs(pd.energy - ref.energy) <= 0.01 * ref.energy
    assert pd.energy >= ref.energy - 1e-6 * ref.energy  # the reference is the optimum
    assert pd.gap <= cfg.tolerance * pd.energy  # certified by the duality gap


def test_block_step_with_held_plants_and_paid_labels_reaches_cvxpy_optimum():
    """The warm start's block-coordinate step: a third of the plants free, the rest held one-hot on
    their labels of a full solve, the labels they use already paid (beta 0)."""
    rng = np.random.default_rng(3)
    pts, _ = grid_farm(rng)
    hyp, _ = sample_nearby_pairs(pts, rng.choice(len(pts), 20, replace=False), rng, 3)
    cfg = coral.CoralConfig(candidates=4)
    full = coral.solve(coral.build_problem(pts, hyp, cfg), cfg)
    fixed = pts[:, 0] > np.percentile(pts[:, 0], 33)
    lab = full.labels
    paid = np.isin(np.arange(len(hyp)), lab[fixed & (lab >= 0)])
    prob = coral.build_problem(pts, hyp, cfg, beta=np.where(paid, 0.0, cfg.beta), fixed=fixed)
    u0 = np.zeros(prob.shape)
    slot = np.argmax(prob.slot_label == np.where(lab >= 0, lab, prob.n_labels)[:, None], axis=1)
    u0[np.arange(len(pts)), slot] = 1.0
    pd = coral.solve(prob, cfg, u0=u0)
    ref = solve_reference(prob, u_fixed=u0)
    assert ref.status == "optimal" and 0 < paid.sum() < len(hyp)
    np.testing.assert_array_equal(pd.u[fixed], u0[fixed])  # held plants do not move
    assert abs(pd.energy - ref.energy) <= 0.01 * ref.energy
    assert pd.gap <= cfg.tolerance * pd.energy
    with pytest.raises(ValueError, match="u_fixed"):
        solve_reference(prob)


def test_fit_lines_recovers_planting_lines_and_warm_start_keeps_ids():
    rng = np.random.default_rng(3)
    pts, lab = grid_farm(rng, n_lines=8, per_line=60)
    res = fit_lines(pts, LineFitConfig())
    assert len(res.lines) == 8
    for ln in res.lines:  # every line is one true line, nearly all of its plants
        truth = lab[ln.plants]
        major = np.bincount(truth[truth >= 0]).argmax()
        assert np.mean(truth == major) >= 0.97
        assert np.sum(lab == major) - np.sum(truth == major) <= 2  # the 3-sigma gate leaves ~0.3 % out
    # next keyframe: the same plants re-estimated (2 cm) plus a few new ones
    pts2 = np.vstack([pts + rng.normal(0, 0.02, pts.shape), pts[:5] + [0.3, 0.0]])
    keys2 = np.r_[np.arange(len(pts)), 10_000 + np.arange(5)]
    warm = fit_lines(pts2, LineFitConfig(), previous=res.state, point_keys=keys2)
    assert sorted(ln.id for ln in warm.lines) == sorted(ln.id for ln in res.lines)
    assert warm.rounds == 1 and warm.iterations < res.iterations
    before = {int(k): int(v) for k, v in zip(res.state.point_keys, res.state.line_of_point, strict=True)}
    after = {int(k): int(v) for k, v in zip(warm.state.point_keys, warm.state.line_of_point, strict=True)}
    same = [before[k] == after[k] for k in before if before[k] >= 0]
    assert np.mean(same) >= 0.99


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="points"):
        fit_lines(np.zeros((5, 1)))
    with pytest.raises(ValueError, match="point_keys"):
        fit_lines(np.zeros((5, 2)), point_keys=np.arange(4))


def test_warm_start_of_primal_and_dual_variables():
    """Re-solving from a solution's primal and dual variables converges at the first gap check."""
    rng = np.random.default_rng(5)
    pts, _ = grid_farm(rng)
    hyp, _ = sample_nearby_pairs(pts, rng.choice(len(pts), 15, replace=False), rng, 3)
    cfg = coral.CoralConfig()
    prob = coral.build_problem(pts, hyp, cfg)
    cold = coral.solve(prob, cfg)
    warm = coral.solve(prob, cfg, u0=cold.u, p0=cold.p, q0=cold.q)
    assert cold.iterations > cfg.check_every and warm.iterations == cfg.check_every
    assert warm.energy == pytest.approx(cold.energy, rel=cfg.tolerance)


def _shared_line_solution(prob, weight):
    """A relaxed solution holding every point on hypothesis 0 at ``weight``, the rest on the outlier
    label (the argmax: outliers whenever ``weight`` < 1/2)."""
    n, s = prob.shape
    u = np.zeros((n, s))
    on = prob.slot_label[:, 0] == 0
    u[on, 0], u[on, -1] = weight, 1.0 - weight
    u[~on, -1] = 1.0
    labels = np.where(on & (weight > 0.5), 0, -1)
    return coral.CoralSolution(u=u, p=np.zeros(prob.K.shape[0]), q=np.zeros((n, s)), labels=labels,
                               energy=prob.energy(u), gap=0.0, iterations=0)


def test_rounding_keeps_a_line_the_relaxation_holds_fractionally():
    """Eight plants 1.4 m apart on y = 0 (offsets 0.2 m), one hypothesis through them, outlier cost
    0.6, label cost 1.6 (beta), lambda 0.24: Eq. 1 at the labelling is 8 x 0.2 + beta = 3.2 with the
    line and 8 x 0.6 = 4.8 without it (their kNN edges stay within the line either way).  Held at
    0.45 by the relaxation, the argmax calls them all clutter; the rounding puts them on the line.
    With a label cost of 4.0 (more than the 3.2 the line saves) they stay clutter, and a group of
    fewer points than ``min_points`` (a line's fewest plants) does not move."""
    x = np.arange(8) * 1.4
    pts = np.column_stack([x, np.where(np.arange(8) % 2, 0.2, -0.2)])
    hyp = np.array([[0.0, 1.0, 0.0]])
    for beta, expect, e_line in ((1.6, 0, 3.2), (4.0, -1, 5.6)):
        cfg = coral.CoralConfig(outlier_cost=0.6, lam=0.24, beta=beta, neighbours=2)
        prob = coral.build_problem(pts, hyp, cfg)
        sol = _shared_line_solution(prob, 0.45)
        assert np.all(sol.labels == -1)
        out = coral.round_outliers(prob, sol)
        assert np.all(out == expect)
        assert np.all(coral.round_outliers(prob, sol, min_points=9) == -1)  # fewer than a line's plants
        assert coral.discrete_energy(prob, np.zeros(8, dtype=int)) == pytest.approx(e_line)
        assert coral.discrete_energy(prob, np.full(8, -1)) == pytest.approx(4.8)


def test_rounding_leaves_held_points_and_far_points():
    """Held (block-coordinate) points keep their label, and a point farther than the outlier cost
    from the line stays an outlier although its largest line weight is on it."""
    x = np.arange(8) * 1.4
    pts = np.column_stack([x, np.r_[np.zeros(7), 0.7]])
    hyp = np.array([[0.0, 1.0, 0.0]])
    cfg = coral.CoralConfig(outlier_cost=0.6, lam=0.24, beta=1.0, neighbours=2)
    fixed = np.zeros(8, dtype=bool)
    fixed[0] = True
    prob = coral.build_problem(pts, hyp, cfg, fixed=fixed)
    out = coral.round_outliers(prob, _shared_line_solution(prob, 0.45))
    assert out.tolist() == [-1, 0, 0, 0, 0, 0, 0, -1]
