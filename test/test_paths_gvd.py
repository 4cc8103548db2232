"""ESDF, GVD and sparse path graph (layer 2) on synthetic row-crop occupancy (osiris_ros/sim/occupancy.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.eval.paths import path_metrics
from osiris_ros.mapping.esdf import EsdfConfig, OccupancyWindow, compute_esdf
from osiris_ros.mapping.gvd import GvdConfig, candidate_cells, extract_gvd
from osiris_ros.mapping.oracle_occupancy import run_on_truth
from osiris_ros.mapping.path_graph import PathGraph, segment_clear
from osiris_ros.sim.occupancy import PATH, PLANT, RowBlock, make_world, observe, truth, window


@pytest.fixture(scope="module")
def world():
    return make_world(RowBlock(lines=3, line_length=12.0))


def _flat_window(nx=60, ny=40, nz=20, vs=0.1):
    occ = np.zeros((nx, ny, nz), bool)
    lab = np.zeros((nx, ny, nz), np.uint8)
    occ[:, :, 5] = True  # ground at z = 0.5 m (k = 5)
    lab[:, :, 5] = PATH
    return occ, lab, OccupancyWindow


def test_esdf_band_and_ground_separation():
    occ, lab, _ = _flat_window()
    vs = 0.1
    # a bush column (plant, 0.3-0.9 m above ground), an unlabelled pebble below step height,
    # a canopy above the robot, and a raised ground-labelled bump: only the bush is an obstacle
    occ[10, 10, 8:14] = True
    lab[10, 10, 8:14] = PLANT
    occ[30, 20, 6] = True  # 0.1 m above ground, unlabelled
    occ[45, 30, 17:19] = True  # 1.2-1.3 m above ground
    lab[45, 30, 17:19] = PLANT
    occ[50, 5, 8] = True
    lab[50, 5, 8] = PATH
    w = OccupancyWindow(np.zeros(3), vs, occ, np.ones_like(occ), lab, np.array([2.0, 2.0, 1.2]))
    e = compute_esdf(w, EsdfConfig())
    assert np.argwhere(e.obstacle).tolist() == [[10, 10]]
    assert np.allclose(e.ground_z, 0.5, atol=1e-5)
    ii, jj = np.meshgrid(np.arange(60), np.arange(40), indexing="ij")
    exact = np.hypot(ii - 10, jj - 10) * vs
    assert np.allclose(e.distance, exact, atol=1e-5)
    assert (e.nearest == [10, 10]).all()


def test_esdf_without_labels_uses_lowest_surface():
    occ, lab, _ = _flat_window()
    lab[:] = 0
    occ[20, 20, 9:12] = True  # 0.4-0.6 m above the (unlabelled) ground: an obstacle
    w = OccupancyWindow(np.zeros(3), 0.1, occ, np.ones_like(occ), lab, np.zeros(3))
    e = compute_esdf(w)
    assert np.argwhere(e.obstacle).tolist() == [[20, 20]]


def test_bad_window_is_named():
    occ, lab, _ = _flat_window()
    with pytest.raises(ValueError, match="labels"):
        OccupancyWindow(np.zeros(3), 0.1, occ, np.ones_like(occ), lab[:, :, :3], np.zeros(3))


def test_gvd_ridge_between_two_walls():
    """Two straight walls 3 m apart: the GVD is the centre line, 2 basis points, clearance 1.5 m."""
    nx, ny, nz = 80, 41, 15
    occ = np.zeros((nx, ny, nz), bool)
    lab = np.zeros((nx, ny, nz), np.uint8)
    occ[:, :, 2] = True
    lab[:, :, 2] = PATH
    for j in (5, 35):
        occ[:, j, 5:10] = True
        lab[:, j, 5:10] = PLANT
    w = OccupancyWindow(np.zeros(3), 0.1, occ, np.ones_like(occ), lab, np.zeros(3))
    e = compute_esdf(w)
    g = extract_gvd(e, GvdConfig(min_clearance=0.4))
    cells = np.argwhere(g.mask)
    assert len(cells) >= nx - 2
    assert set(cells[:, 1].tolist()) <= {20}
    assert (g.basis[g.mask] == 2).all()
    assert np.allclose(e.distance[g.mask], 1.5)


def test_gvd_only_over_seen_ground():
    """The corridor of two walls, its ground seen only for x < 4 m (beyond, the map knows only the air
    at the walls' tops): the GVD stops where the seen ground stops."""
    nx, ny, nz = 80, 41, 15
    occ = np.zeros((nx, ny, nz), bool)
    lab = np.zeros((nx, ny, nz), np.uint8)
    observed = np.zeros_like(occ)
    occ[:40, :, 2] = True
    lab[:40, :, 2] = PATH
    observed[:40] = True
    observed[40:, :, 9:] = True  # air above the walls' tops only
    for j in (5, 35):
        occ[:, j, 5:10] = True
        lab[:, j, 5:10] = PLANT
    w = OccupancyWindow(np.zeros(3), 0.1, occ, observed | occ, lab, np.zeros(3))
    e = compute_esdf(w)
    assert e.ground_seen[:40, 6:35].all() and not e.ground_seen[45:, 6:35].any()
    g = extract_gvd(e)
    cells = np.argwhere(g.mask)
    assert len(cells) >= 35 and cells[:, 0].max() < 42


def test_path_graph_single_window(world):
    seen = np.ones(world.occupied.shape[:2], bool)
    e = compute_esdf(window(world, (6.0, 3.0), 30.0, seen))
    g = extract_gvd(e)
    pg = PathGraph()
    up = pg.update(g, e)
    assert len(up.nodes) == len(pg) > 10 and up.edges and not up.removed
    pos = {n.id: np.array(n.position) for n in pg.nodes()}
    clr = {n.id: n.clearance for n in pg.nodes()}
    m = path_metrics(pos, clr, pg.edges, truth(world.block), GvdConfig().min_clearance)
    assert m.clearance_ok == 1.0
    assert m.crossing_edges == 0
    assert m.in_lanes >= 0.95
    # same window again: nothing changed, so the same places keep their ids; a fresh graph
    # extracts the same places
    up2 = pg.update(g, e)
    assert not up2.removed and not up2.nodes and {n.id: n.position for n in pg.nodes()} == {
        i: tuple(p) for i, p in pos.items()}
    fresh = PathGraph()
    fresh.update(g, e)
    tree = cKDTree(np.array(list(pos.values()))[:, :2])
    assert tree.query(np.array([n.position[:2] for n in fresh.nodes()]))[0].max() < 1e-9


def _drive(world, pg: PathGraph, poses, radius=6.0):
    seen = np.zeros(world.occupied.shape[:2], bool)
    snapshots = []
    for (x, y), heading in poses:
        observe(world, seen, (x, y), heading)
        e = compute_esdf(window(world, (x, y), radius, seen))
        pg.update(extract_gvd(e), e)
        snapshots.append({n.id: n.position for n in pg.nodes()})
    return snapshots


def test_path_graph_over_a_drive(world):
    """Up lane 0, a U-turn past the line ends, back down lane 1, windows of 12 m: the path graph keeps
    its clearance, stays in the lanes, never crosses a line, covers each lane with one chain, and the
    places seen early keep their ids to the end."""
    b = world.block
    y0, y1 = b.lane_spacing / 2, 1.5 * b.lane_spacing
    poses = [((x, y0), 0.0) for x in np.arange(-4.5, b.line_length + 0.5, 0.5)]
    poses += [((b.line_length + 0.5, y), np.pi / 2) for y in np.arange(y0 + 0.5, y1, 0.5)]
    poses += [((x, y1), np.pi) for x in np.arange(b.line_length + 0.5, -4.5, -0.5)]
    pg = PathGraph()
    snaps = _drive(world, pg, poses)
    pos = {n.id: np.array(n.position) for n in pg.nodes()}
    clr = {n.id: n.clearance for n in pg.nodes()}
    traj = np.array([p for p, _ in poses])
    m = path_metrics(pos, clr, pg.edges, truth(b), GvdConfig().min_clearance, traj)
    assert m.clearance_ok == 1.0
    assert m.in_lanes >= 0.95
    assert m.crossing_edges == 0
    assert [lane.id for lane in m.lanes] == [0, 1]
    for lane in m.lanes:
        assert lane.components == 1 and lane.coverage >= 0.85, lane
    # lane 0's places once the robot has left it are still there, with the same ids and positions
    left = snaps[len(poses) // 2]
    lane0 = {i: p for i, p in left.items() if abs(p[1] - y0) < 0.8 and 0 < p[0] < b.line_length - 2}
    assert len(lane0) >= 5
    assert all(i in pos and np.allclose(pos[i], p) for i, p in lane0.items())


def test_path_links_to_rows():
    from osiris_ros.graph.path_links import places_in_rows
    from osiris_ros.graph.scene_graph import RowAttrs

    rows = [RowAttrs(3.0, (1.0, 0.0), (0.0, y), (12.0, y)) for y in (1.5, 4.5)]
    xy = np.array([[6.0, 1.5], [6.0, 4.4], [6.0, 3.0], [13.0, 1.5], [-0.5, 4.5]])
    inside = places_in_rows(xy, rows)
    # a place on the line between the two rows is in both lanes' half-widths (a shared line)
    assert inside.tolist() == [[True, False], [False, True], [True, True], [False, False], [False, False]]


def test_path_graph_on_the_demo_farm(small_farm):  # noqa: F811
    """Layer 2 on the demo farm's exact surface (oracle occupancy from the simulator's depth and
    semantics) over the drive up berry lane 1 into the headland: every place keeps the clearance,
    >= 95 % lie in true lanes, no edge crosses a planting line, lane 1 is one chain along its length."""
    import json

    truth = json.loads(small_farm.ground_truth.read_text())
    run = run_on_truth(small_farm.farm_dir, duration=21.0, keyframe_distance=1.0)
    g = run.places.graph
    pos = {n.id: np.array(n.position) for n in g.nodes()}
    clr = {n.id: n.clearance for n in g.nodes()}
    m = path_metrics(pos, clr, g.edges, truth, GvdConfig().min_clearance, run.trajectory_xy)
    assert m.nodes >= 10
    assert m.clearance_ok == 1.0
    assert m.in_lanes >= 0.95
    assert m.crossing_edges == 0
    driven = [lane for lane in m.lanes if lane.driven[1] - lane.driven[0] > 15.0]
    assert driven, m.lanes
    for lane in driven:
        assert lane.components == 1 and lane.coverage >= 0.9, lane


def test_no_edge_squeezes_between_a_lines_last_bush_and_its_end_post():
    """A planting line ends in a bush, then 1.1 m of open ground, then its end post: a robot-wide
    gap the GVD refuses (less than twice its clearance), so no straight edge, split check, stitch or
    free-space join (they all use ``segment_clear``) may pass it either (it did at 0.4 m on the demo)."""
    occ, lab, _ = _flat_window(nx=60, ny=60)
    ii, jj = np.meshgrid(np.arange(60) * 0.1, np.arange(60) * 0.1, indexing="ij")
    bush = np.hypot(ii - 2.0, jj - 3.0) <= 0.35
    occ[bush, 7:14] = True
    lab[bush, 7:14] = PLANT
    occ[34, 30, 6:18] = True  # post at x = 3.4 m: 1.1 m beyond the bush's last cell (x = 2.3 m)
    lab[34, 30, 6:18] = 5
    w = OccupancyWindow(np.zeros(3), 0.1, occ, np.ones_like(occ), lab, np.array([3.0, 1.0, 1.2]))
    e = compute_esdf(w)
    config = PathGraph().config
    across = (np.array([2.85, 1.5, 0.0]), np.array([2.85, 4.5, 0.0]))  # through the gap's middle
    beside = (np.array([4.5, 1.5, 0.0]), np.array([4.5, 4.5, 0.0]))  # 1.1 m past the post
    assert 0.4 <= float(e.distance[24:34, 30].max()) < config.gvd.min_clearance  # wide enough at 0.4 m
    assert not segment_clear(e, *across, config.edge_min_clearance)
    assert segment_clear(e, *beside, config.edge_min_clearance)
    assert config.edge_min_clearance >= config.gvd.min_clearance


def test_group_best_takes_the_highest_score_and_the_first_cell_on_ties():
    from scipy import ndimage

    from osiris_ros.mapping.path_graph import _EIGHT, _group_best

    rng = np.random.default_rng(8)
    mask = rng.random((60, 50)) < 0.3
    score = rng.random((60, 50))  # no ties: scipy's maximum_position is the reference
    lab, n = ndimage.label(mask, _EIGHT)
    want = np.array(ndimage.maximum_position(np.where(mask, score, -np.inf), lab, np.arange(1, n + 1)))
    np.testing.assert_array_equal(_group_best(mask, score), want)
    assert n > 50
    tied = np.zeros((5, 8), bool)
    tied[1, 2:7] = tied[3, 0] = True
    flat = np.where(tied, 2.0, 0.0)
    flat[1, 5] = 3.0  # the best of the first group; the second group is one cell
    np.testing.assert_array_equal(_group_best(tied, flat), [[1, 5], [3, 0]])
    flat[1, 5] = 2.0  # all equal: the first in row-major order
    np.testing.assert_array_equal(_group_best(tied, flat), [[1, 2], [3, 0]])
    assert _group_best(np.zeros((4, 4), bool), flat[:4, :4]).shape == (0, 2)


def test_count_basis_by_the_lower_pairs_equals_all_pairs(world):
    """count_basis computes the symmetric distinct-obstacle test for the pairs (k, j < k) of a cell's
    9 neighbourhood cells only: the same counts as the full 9 x 9 test."""
    from osiris_ros.mapping.gvd import _RING, _distinct, count_basis

    e = compute_esdf(window(world, (6.0, 3.0), 30.0, np.ones(world.occupied.shape[:2], bool)))
    config = GvdConfig()
    cells = np.argwhere(candidate_cells(e, config))
    got = count_basis(e, cells, config)
    nx, ny = e.shape
    nb = np.concatenate([cells[:, None, :], cells[:, None, :] + _RING[None]], axis=1)
    valid = (nb[..., 0] >= 0) & (nb[..., 0] < nx) & (nb[..., 1] >= 0) & (nb[..., 1] < ny)
    par = e.nearest[np.where(valid, nb[..., 0], 0), np.where(valid, nb[..., 1], 0)].astype(np.int64)
    valid &= par[..., 0] >= 0
    distinct = _distinct(cells[:, None, None, :], par[:, :, None, :], par[:, None, :, :], config)
    rep = np.zeros(valid.shape, bool)
    for k in range(9):
        rep[:, k] = valid[:, k] & ~(rep[:, :k] & ~distinct[:, k, :k]).any(axis=1)
    np.testing.assert_array_equal(got, rep.sum(axis=1))
    assert (got >= 2).sum() > 20 and got.max() >= 3


def test_distance_transform_equals_scipys() -> None:
    from scipy import ndimage

    from osiris_ros.mapping.esdf import distance_transform

    rng = np.random.default_rng(7)
    for fill in (0.02, 0.3, 0.9, 0.999):
        mask = rng.random((63, 41)) < fill
        mask[rng.integers(63), rng.integers(41)] = False
        got = distance_transform(mask)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, ndimage.distance_transform_edt(mask))
    mask = np.zeros((9, 9), bool)
    mask[1:8, 1:8] = True
    assert distance_transform(mask)[4, 4] == 4.0 and distance_transform(mask)[1, 1] == 1.0
    np.testing.assert_array_equal(distance_transform(np.ones((5, 5), bool)),
                                  ndimage.distance_transform_edt(np.ones((5, 5), bool)))
