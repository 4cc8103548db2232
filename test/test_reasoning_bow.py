"""The common bow of a block's planting lines (reasoning/bow.py): measured, used, and put back."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from osiris_ros.reasoning.bow import BlockBow, estimate_bow
from osiris_ros.reasoning.geometry import planting_line_distances
from osiris_ros.reasoning.lines import PlantingLine
from osiris_ros.reasoning.scene import SceneConfig, SceneReasoner, reason
from osiris_ros.reasoning.testbeds import perturbed_case, profile_truth, scored

ROOT = Path(__file__).resolve().parents[1]


def _truth_lines(doc: dict) -> tuple[np.ndarray, list[PlantingLine]]:
    """The truth's plants (N, 2) and its planting lines as PlantingLines (membership only)."""
    index = {p["id"]: k for k, p in enumerate(doc["plants"])}
    pts = np.array([p["position"][:2] for p in doc["plants"]], dtype=np.float64)
    lines = []
    for ln in doc["lines"]:
        idx = np.array([index[i] for i in ln["plants"]])
        a, b = pts[idx].min(axis=0), pts[idx].max(axis=0)
        d = (b - a) / np.linalg.norm(b - a)
        lines.append(PlantingLine(id=ln["id"], line=np.r_[-d[1], d[0], -d[1] * a[0] + d[0] * a[1]], start=a,
                                  end=b, plants=idx, rms=0.0, plant_spacing=1.0))
    return pts, lines


def test_the_bow_the_vineyard_rows_share_is_measured_and_straight_rows_have_none() -> None:
    pts, lines = _truth_lines(profile_truth(ROOT / "config" / "farms" / "vineyard.yaml"))
    bow = estimate_bow(pts, lines, 12, 0.5)
    assert bow is not None
    # each row's own parabola, in the bow's frame: the same curvature within 10 %
    own = [np.polyfit(pts[ln.plants] @ bow.direction - bow.t0, pts[ln.plants] @ bow.normal, 2)[0]
           for ln in lines]
    assert abs(bow.c - np.median(own)) < 0.1 * abs(np.median(own))
    flat = bow.straighten(pts)
    for ln in lines:  # straightened, each row is straight to a few centimetres
        t, o = flat[ln.plants] @ bow.direction, flat[ln.plants] @ bow.normal
        assert np.std(o - np.polyval(np.polyfit(t, o, 1), t)) < 0.06
    np.testing.assert_allclose(bow.bend(flat), pts, atol=1e-9)
    pts, lines = _truth_lines(profile_truth(ROOT / "config" / "farms" / "demo.yaml"))
    assert estimate_bow(pts, lines, 12, 0.5) is None  # straight rows


def test_lines_that_bend_one_way_but_disagree_make_no_common_bow() -> None:
    rng = np.random.default_rng(3)
    t = np.linspace(-20.0, 20.0, 30)
    pts, lines = [], []
    for k, c in enumerate((0.002, -0.002, 0.002, -0.002)):  # alternate bows: no common one
        p = np.column_stack([t, 3.0 * k + c * t * t + rng.normal(0.0, 0.05, len(t))])
        lines.append(PlantingLine(id=k, line=np.array([0.0, 1.0, 3.0 * k]), start=p[0], end=p[-1],
                                  plants=np.arange(len(t)) + len(t) * k, rms=0.0, plant_spacing=1.4))
        pts.append(p)
    assert estimate_bow(np.vstack(pts), lines, 12, 0.3) is None


@pytest.mark.parametrize("seed", [2, 3])
def test_bowed_rows_at_hard_noise_are_whole_lines_on_their_own_curves(seed: int) -> None:
    """The vineyard profile bows 0.8 m over 40 m; at 0.25 m noise, 30 % dropped and 20 % clutter a
    straight fit holds half rows (seed 2: recall 0.78)."""
    gt, pp = perturbed_case(profile_truth(ROOT / "config" / "farms" / "vineyard.yaml"), "hard", seed)
    straight = scored(reason(pp.positions, pp.ids, None, SceneConfig(bent_blocks=False)), gt, pp, "source")
    st = reason(pp.positions, pp.ids, None, SceneConfig())
    bent = scored(st, gt, pp, "source")
    assert st.state.bow is not None
    assert bent["lines"]["recall"] >= 0.95 > straight["lines"]["recall"] + 0.02
    assert bent["lines"]["precision"] >= straight["lines"]["precision"]
    assert bent["sections"]["exact"] and len(st.lines) == 7
    # the lines come back on the bow: their plants, at their own positions, are near their polylines
    tol = st.state.lines.scale.tolerance
    for ln in st.lines:
        dist = planting_line_distances(pp.positions[ln.plants, :2], ln)
        assert np.median(dist) < 0.5 * tol and np.percentile(dist, 90) < 1.25 * tol
        assert len(ln.vertices) >= 10  # sampled along the curve, not a chord
    chord = replace(st.lines[0], vertices=None)  # the same line straight: its middle is off the row
    assert np.median(planting_line_distances(pp.positions[chord.plants, :2], chord)) > np.median(
        planting_line_distances(pp.positions[chord.plants, :2], st.lines[0]))


def test_a_warm_pass_keeps_the_bow_and_the_line_ids() -> None:
    gt, pp = perturbed_case(profile_truth(ROOT / "config" / "farms" / "vineyard.yaml"), "hard", 2)
    reasoner = SceneReasoner(SceneConfig())
    first = reasoner.reason(pp.positions, pp.ids)
    bow = reasoner.state.bow
    assert bow is not None
    keep = np.random.default_rng(0).random(len(pp.ids)) < 0.95  # a few plants merged away
    second = reasoner.reason(pp.positions[keep], pp.ids[keep])
    assert reasoner.state.bow is bow and second.stats["rounds"] <= 2
    assert sorted(ln.id for ln in second.lines) == sorted(ln.id for ln in first.lines)


def test_a_bow_straightens_and_bends_back() -> None:
    bow = BlockBow(direction=np.array([0.6, 0.8]), t0=5.0, c=0.01)
    p = np.random.default_rng(1).normal(0.0, 10.0, (50, 3))
    np.testing.assert_allclose(bow.bend(bow.straighten(p)), p, atol=1e-9)
    assert np.array_equal(bow.straighten(p)[:, 2], p[:, 2])
    moved = bow.straighten(p)[:, :2] - p[:, :2]
    np.testing.assert_allclose(moved @ bow.direction, 0.0, atol=1e-9)  # across the rows only
    np.testing.assert_allclose(replace(bow, c=0.0).straighten(p), p)


def test_beyond_its_stretch_the_bow_goes_on_along_its_tangent() -> None:
    bow = BlockBow(direction=np.array([1.0, 0.0]), t0=0.0, c=0.01, t_min=-10.0, t_max=10.0)
    p = np.array([[5.0, 0.0], [10.0, 0.0], [30.0, 0.0], [-30.0, 0.0]])
    np.testing.assert_allclose(bow.offset(p)[:, 1], [0.25, 1.0, 1.0 + 0.2 * 20.0, 1.0 + 0.2 * 20.0])
    assert bow.covers(p[:2]) and not bow.covers(p)


def test_a_block_that_grows_past_its_measured_bow_is_measured_again() -> None:
    """Six rows 3 m apart bowing 1 m over 100 m: the bow measured on the first 40 m is measured again
    over the whole block, and the lines keep their ids."""
    rng = np.random.default_rng(5)
    x = np.arange(0.0, 100.0, 1.2)
    pts = np.vstack([np.column_stack([x, 3.0 * k + 4e-4 * (x - 50.0) ** 2]) for k in range(6)])
    pts = pts + rng.normal(0.0, 0.05, pts.shape)
    reasoner = SceneReasoner(SceneConfig())
    early = pts[:, 0] < 40.0
    first = reasoner.reason(pts[early], np.flatnonzero(early))
    assert reasoner.state.bow is not None and reasoner.state.bow.t_max < 45.0
    whole = reasoner.reason(pts, np.arange(len(pts)))
    bow = reasoner.state.bow
    assert bow.t_max - bow.t_min > 95.0 and abs(abs(bow.c) - 4e-4) < 0.4e-4
    assert len(whole.lines) == 6 and all(len(ln.plants) >= 0.97 * len(x) for ln in whole.lines)
    assert sorted(ln.id for ln in whole.lines) == sorted(ln.id for ln in first.lines)
