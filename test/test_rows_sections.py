"""Rows and sections (III-F, III-G) and the full reasoning on perturbed ground-truth plant sets:
the demo farm of the simulator, the real Riseholme vineyard map and a block of short rows, with
sequential RANSAC and Hough as peers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_survey import RISEHOLME

from osiris_ros.eval.ground_truth import from_dict, perturb_plants
from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics
from osiris_ros.reasoning import baselines
from osiris_ros.reasoning.rows import find_rows
from osiris_ros.reasoning.scene import SceneConfig, SceneReasoner, reason
from osiris_ros.reasoning.sections import find_sections
from osiris_ros.reasoning.survey import read_survey
from osiris_ros.reasoning.testbeds import riseholme_truth

ROOT = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2)


def grid_truth(blocks: list[dict]) -> dict:
    """Ground-truth document of blocks of straight lines along x: each block {"lines", "spacing",
    "step", "length", "y0", "crop"} is a section whose consecutive lines form rows."""
    plants, lines, rows, sections = [], [], [], []
    for s_id, b in enumerate(blocks):
        ids = []
        for k in range(b["lines"]):
            lid = len(lines)
            pl = []
            for x in np.arange(0.0, b["length"], b["step"]):
                pid = len(plants)
                plants.append({"id": pid, "position": [float(x), b["y0"] + k * b["spacing"], 0.0],
                               "crop": b["crop"], "line": lid, "section": s_id})
                pl.append(pid)
            lines.append({"id": lid, "points": [], "crop": b["crop"], "section": s_id, "plants": pl})
            ids.append(lid)
        rids = []
        for a, c in zip(ids[:-1], ids[1:], strict=True):
            rids.append(len(rows))
            rows.append({"id": len(rows), "lines": [a, c], "centerline": [], "width": b["spacing"],
                         "section": s_id})
        sections.append({"id": s_id, "crop": b["crop"], "rows": rids, "lines": ids, "polygon": []})
    return {"schema": "osiris_ground_truth/1", "frame": "odom", "farm": "grid", "plants": plants,
            "lines": lines, "rows": rows, "sections": sections, "lanes": [], "posts": []}


@pytest.fixture(scope="module")
def demo_truth():
    from osiris_ros.sim.farm import generate_farm
    from osiris_ros.sim.profile import load_profile

    farm, _ = generate_farm(load_profile(ROOT / "config" / "farms" / "demo.yaml"))
    return farm.ground_truth


@pytest.fixture(scope="module")
def riseholme_doc(real_data):
    plants = read_survey(real_data / RISEHOLME / "riseholme_vineyard_easting_northing_vines.csv")
    return riseholme_truth(plants.names, plants.positions)


def _run(method: str, pp, cfg: SceneConfig) -> EstimatedStructure:
    if method == "coral":
        st = reason(pp.positions, pp.ids, None, cfg)
        return EstimatedStructure.from_scene(st, pp.positions, pp.ids)
    fit = baselines.sequential_ransac if method == "ransac" else baselines.hough_lines
    b = fit(pp.positions, cfg.line_config())
    rows, _ = find_rows(b.lines, cfg.row_config())
    secs, _ = find_sections(b.lines, rows, None, cfg.section_config())
    return EstimatedStructure(pp.ids, pp.positions, None, {ln.id: {int(pp.ids[i]) for i in ln.plants}
                                                           for ln in b.lines},
                              {r.id: r.lines for r in rows}, {s.id: {"rows": s.rows, "lines": s.lines}
                                                              for s in secs})


def _scores(doc: dict, method: str) -> np.ndarray:
    """Mean over SEEDS of [lines P, lines R, rows P, rows R, sections exact] with 0.1 m noise,
    10 % of the plants dropped and 5 % clutter."""
    gt = from_dict(doc)
    out = []
    for seed in SEEDS:
        pp = perturb_plants(gt, np.random.default_rng(seed), noise=0.1, drop=0.1, clutter=0.05)
        m = structure_metrics(_run(method, pp, SceneConfig()), gt)
        out.append([m["lines"]["precision"], m["lines"]["recall"], m["rows"]["precision"],
                    m["rows"]["recall"], float(m["sections"]["exact"])])
    return np.array(out)


@pytest.mark.parametrize("scene", ["demo", "riseholme"])
def test_structure_on_perturbed_plants(scene, demo_truth, riseholme_doc):
    doc = demo_truth if scene == "demo" else riseholme_doc
    coral = _scores(doc, "coral")
    assert np.all(coral[:, :4].mean(axis=0) >= 0.98), coral
    assert np.all(coral[:, 4] == 1.0)  # sections exact in every run
    hough = _scores(doc, "hough").mean(axis=0)
    ransac = _scores(doc, "ransac").mean(axis=0)
    mean = coral.mean(axis=0)
    assert mean[0] + mean[1] >= hough[0] + hough[1]  # (both ~0.99 here: the shared post-processing)
    # On these well separated straight lines greedy RANSAC is as good (within 1 %) ...
    assert mean[0] + mean[1] >= ransac[0] + ransac[1] - 0.01


def test_short_rows_block_needs_the_smoothness_prior():
    """... but where the columns of a planting grid hold more plants than its short rows (20 lines of
    8 plants), greedy inlier maximisation picks the columns; CORAL's neighbourhood smoothness keeps
    the planting lines."""
    doc = grid_truth([{"lines": 20, "spacing": 2.5, "step": 1.2, "length": 9.5, "y0": 0.0, "crop": "apple"}])
    coral = _scores(doc, "coral").mean(axis=0)
    for peer in ("ransac", "hough"):
        other = _scores(doc, peer).mean(axis=0)
        assert coral[0] > other[0] + 0.5 and coral[1] > other[1] + 0.5
    assert coral[0] >= 0.95 and coral[1] >= 0.85


def test_rows_sections_by_geometry_and_crop():
    """Two blocks side by side 3.6 m apart: 5 lines 3 m apart, then 4 lines 2 m apart.  Geometry alone
    splits them at the spacing change; crops split them too; a line belongs to two rows."""
    doc = grid_truth([{"lines": 5, "spacing": 3.0, "step": 1.0, "length": 30.0, "y0": 0.0, "crop": "berry"},
                      {"lines": 4, "spacing": 2.0, "step": 1.5, "length": 30.0, "y0": 15.6, "crop": "grape"}])
    gt = from_dict(doc)
    pos = gt.positions
    for crops in (None, gt.crops):
        st = reason(pos, None, crops, SceneConfig(row_spacing_max=4.0))
        assert len(st.lines) == 9
        # rows: 4 + 3 inside the blocks, plus the 3.6 m lane between them
        widths = sorted(round(r.width, 1) for r in st.rows)
        assert widths == [2.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0, 3.6]
        shared = [lid for lid in {ln.id for ln in st.lines} if sum(lid in r.lines for r in st.rows) == 2]
        assert len(shared) == 7  # every line but the two outermost is in two rows
        m = structure_metrics(EstimatedStructure.from_scene(st, pos), gt, radius=0.1)
        assert m["lines"]["precision"] == m["lines"]["recall"] == 1.0
        berry = {ln.id for ln in st.lines if np.all(pos[ln.plants, 1] < 13)}
        grape = {ln.id for ln in st.lines} - berry
        groups = [set(s.lines) for s in st.sections]
        assert any(berry <= g for g in groups) and any(grape <= g for g in groups)
        # only the lane between the blocks (its two lines) can join lines of both blocks
        assert all(len(g & berry) <= 1 or len(g & grape) <= 1 for g in groups)
        if crops is not None:  # with crops the blocks are exact, the mixed lane is apart
            assert berry in groups and grape in groups
            assert {s.crop for s in st.sections if set(s.lines) in (berry, grape)} == {"berry", "grape"}
    # without the middle line of the berry block, the lane is 6 m wide: above row_spacing_max, no row
    keep = np.array([p["line"] != 2 for p in doc["plants"]])
    st = reason(pos[keep], None, None, SceneConfig())
    assert not any(r.width > 5 for r in st.rows)
    # with a larger bound the pair of lines 6 m apart forms a row only when no line runs between them
    st = reason(pos, None, None, SceneConfig(row_spacing_max=6.5))
    assert not any(abs(r.width - 6.0) < 0.3 for r in st.rows)


def test_sections_allow_for_missing_plants():
    """A line of a block missing 2 plants in 5 has median step two in-row spacings (the others one):
    its spacing allowing for missing plants is the block's, so the block stays one section (the median
    steps split it).  Lines whose plants really are 1.8 x farther apart still start a new section."""
    rng = np.random.default_rng(3)
    doc = grid_truth([{"lines": 5, "spacing": 3.0, "step": 1.0, "length": 30.0, "y0": 0.0, "crop": "berry"}])
    gt = from_dict(doc)
    idx = np.arange(30)
    missing = {lid: set() for lid in gt.lines}
    missing[2] = {int(p) for p, k in zip(sorted(gt.lines[2]), idx, strict=True) if k % 2 and k % 5}
    keep = np.array([p not in missing[2] for p in gt.plant_ids])
    pos = gt.positions[keep] + rng.normal(0, 0.05, (int(keep.sum()), 3)) * [1, 1, 0]
    st = reason(pos, gt.plant_ids[keep], None, SceneConfig())
    assert len(st.lines) == 5 and len(st.rows) == 4
    sparse = next(ln for ln in st.lines if abs(pos[ln.plants, 1].mean() - 6.0) < 0.5)
    assert sparse.plant_spacing > 1.8  # the median step: two spacings
    assert len(st.sections) == 1
    old = find_sections(st.lines, st.rows, None, SceneConfig().section_config())[0]  # median steps
    assert len(old) > 1
    two = grid_truth([{"lines": 3, "spacing": 3.0, "step": 1.0, "length": 30.0, "y0": 0.0, "crop": "a"},
                      {"lines": 2, "spacing": 3.0, "step": 1.8, "length": 30.0, "y0": 9.0, "crop": "b"}])
    gt2 = from_dict(two)
    pos2 = gt2.positions + rng.normal(0, 0.05, gt2.positions.shape) * [1, 1, 0]
    st2 = reason(pos2, gt2.plant_ids, None, SceneConfig())
    assert len(st2.lines) == 5 and len(st2.rows) == 4
    # the two blocks' rows apart, and the lane between them (a row of each spacing) on its own, as before
    groups = sorted(len(s.rows) for s in st2.sections)
    assert groups == [1, 1, 2]
    assert groups == sorted(len(s.rows) for s in find_sections(st2.lines, st2.rows, None,
                                                                SceneConfig().section_config())[0])


def _lines_of(points: np.ndarray, groups: list[np.ndarray]) -> list:
    """Planting lines (total least squares, ids 0..) of the plant index ``groups`` of ``points``."""
    from osiris_ros.reasoning.geometry import tls_fit
    from osiris_ros.reasoning.lines import _chain_line

    out = []
    for k, idx in enumerate(groups):
        ln = _chain_line(points, [(tls_fit(points[idx])[0], idx)])
        ln.id = k
        out.append(ln)
    return out


@pytest.mark.parametrize("short_scatter, sections", [(0.6, 1), (0.05, 2)])
def test_row_widths_split_sections_beyond_their_uncertainty(short_scatter, sections):
    """A row width is the difference of two lines' offsets, each known to its scatter / sqrt(plants).
    Rows 2.0 m and 2.7 m wide sharing a line (a 29 % change, beyond the 25 % of a new section): when
    the third line has 6 plants scattered by 0.6 m, the widths are within three standard errors of
    each other (0.7 m against 3 x 0.25 m): one section; the same line with 0.05 m of scatter splits.
    Without the plants (the relative change alone) the rows always split.  (This replaces a check on
    one run of the vineyard profile's hard case where a short scattered line made the case; with the
    lines found whole there the case no longer arises.)"""
    rng = np.random.default_rng(0)
    x = np.arange(30) * 1.0
    a = np.column_stack([x, rng.normal(0.0, 0.05, 30)])
    b = np.column_stack([x, 2.0 + rng.normal(0.0, 0.05, 30)])
    xc = np.arange(6) * 5.0 + 2.0
    c = np.column_stack([xc, -2.7 + np.resize([1.0, -1.0], 6) * short_scatter])
    pts = np.vstack([a, b, c])
    lines = _lines_of(pts, [np.arange(30), np.arange(30, 60), np.arange(60, 66)])
    rows, _ = find_rows(lines, SceneConfig().row_config())
    assert sorted(r.lines for r in rows) == [(0, 1), (0, 2)]
    cfg = SceneConfig().section_config()
    secs = find_sections(lines, rows, None, cfg, points=pts, sigma=0.05)[0]
    assert len(secs) == sections
    assert len(find_sections(lines, rows, None, cfg)[0]) == 2


def test_stable_ids_across_keyframes():
    doc = grid_truth([{"lines": 6, "spacing": 3.0, "step": 1.0, "length": 40.0, "y0": 0.0, "crop": "berry"}])
    gt = from_dict(doc)
    rng = np.random.default_rng(4)
    order = np.argsort(gt.positions[:, 0])  # the robot drives along x: plants appear progressively
    reasoner = SceneReasoner()
    prev = None
    for frac in (0.5, 0.75, 1.0):
        sel = order[: int(frac * len(order))]
        st = reasoner.reason(gt.positions[sel] + rng.normal(0, 0.05, (len(sel), 3)) * [1, 1, 0],
                             gt.plant_ids[sel])
        assert len(st.lines) == 6 and len(st.rows) == 5 and len(st.sections) == 1
        if prev is not None:
            assert {ln.id for ln in st.lines} == {ln.id for ln in prev.lines}
            assert {r.id: r.lines for r in st.rows} == {r.id: r.lines for r in prev.rows}
            assert [s.id for s in st.sections] == [s.id for s in prev.sections]
            same = [st.plant_to_line[k] == v for k, v in prev.plant_to_line.items()]
            assert all(same)
        prev = st


def test_farm_profile_validation():
    with pytest.raises(ValueError, match="unknown parameter"):
        SceneConfig.from_mapping({"row_spacing": 2.0})
    with pytest.raises(ValueError, match="row_spacing_min"):
        SceneConfig.from_mapping({"row_spacing_min": 3.0, "row_spacing_max": 2.0})
    with pytest.raises(ValueError, match="must be a number"):
        SceneConfig.from_mapping({"coral_beta": "big"})
    assert SceneConfig.from_mapping({"coral_neighbours": "8"}).coral_neighbours == 8
    with pytest.raises(ValueError, match="positions"):
        reason(np.zeros((4, 4)))
