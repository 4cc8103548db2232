"""The paper's metrics (IV-B): objects % found / % correct, Eq. 2 precision / recall, sections exact."""

from __future__ import annotations

import numpy as np
import pytest

from osiris_ros.eval.ground_truth import from_dict
from osiris_ros.eval.metrics import (
    EstimatedStructure,
    evaluate,
    match_plants,
    object_metrics,
    one_to_one,
    set_precision_recall,
    structure_metrics,
)
from osiris_ros.graph import json_io
from osiris_ros.reasoning.survey import SurveyPlants, build_graph


def truth_doc() -> dict:
    """Two lines of 4 plants (one row), one section."""
    plants = [{"id": 10 + k, "position": [float(k % 4), 3.0 * (k // 4), 0.0], "crop": "grape", "line": k // 4,
               "section": 0} for k in range(8)]
    return {"schema": "osiris_ground_truth/1", "frame": "odom", "farm": "t", "plants": plants,
            "lines": [{"id": 0, "points": [], "plants": [10, 11, 12, 13]},
                      {"id": 1, "points": [], "plants": [14, 15, 16, 17]}],
            "rows": [{"id": 0, "lines": [0, 1], "centerline": [], "width": 3.0, "section": 0}],
            "sections": [{"id": 0, "crop": "grape", "rows": [0], "lines": [0, 1], "polygon": []}],
            "lanes": [], "posts": []}


def test_eq2_precision_recall_by_hand():
    gt = [{1, 2, 3, 4}, {5, 6, 7, 8}]
    assert set_precision_recall([{1, 2, 3, 4}, {5, 6, 7, 8}], gt) == (1.0, 1.0)
    # under-segmentation: one estimated line holding both -> precision 0.5, recall 1
    assert set_precision_recall([{1, 2, 3, 4, 5, 6, 7, 8}], gt) == (0.5, 1.0)
    # over-segmentation: each true line in two halves -> precision 1, recall 0.5
    assert set_precision_recall([{1, 2}, {3, 4}, {5, 6}, {7, 8}], gt) == (1.0, 0.5)
    assert set_precision_recall([], gt) == (0.0, 0.0)


def test_objects_found_and_correct_label_aware():
    gt = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0], [6, 0, 0]], float)
    est = np.array([[0.1, 0, 0], [2.3, 0, 0], [4.9, 0, 0], [20, 0, 0]], float)
    m = object_metrics(est, gt, 0.5)
    assert (m["found"], m["correct"]) == (50.0, 50.0)
    m = object_metrics(est, gt, 0.5, ["grape", "berry", "grape", "grape"], ["grape"] * 4)
    assert (m["found"], m["correct"]) == (25.0, 25.0)


def test_distinct_counts_a_plant_estimated_twice_once():
    # plant 0 estimated twice (0.1 and 0.3 m off), plant 1 once, a phantom: correct 3 of 4, distinct
    # 2 of 4; greedy one-to-one pairs the nearest first, so the 0.3 m estimate is the one left over
    gt = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0]], float)
    est = np.array([[0.1, 0, 0], [-0.3, 0, 0], [2.2, 0, 0], [9, 0, 0]], float)
    m = object_metrics(est, gt, 0.5)
    assert (m["found"], m["correct"], m["distinct"], m["n_one_to_one"]) == (
        pytest.approx(200 / 3), 75.0, 50.0, 2)
    assert one_to_one(est[[1, 0]], gt[:1], 0.5) == 1
    assert object_metrics(est[:0], gt, 0.5)["distinct"] == 0.0


def test_matching_nearest_true_plant_within_radius():
    gt = np.array([[0.0, 0.0], [1.0, 0.0]])
    est = np.array([[0.05, 0.0], [0.6, 0.0], [5.0, 5.0]])
    assert match_plants(est, gt, 0.5) == {0: 0, 1: 1}  # clutter far away matches nothing


def test_structure_metrics_with_clutter_and_missed_plants():
    gt = from_dict(truth_doc())
    pos = np.vstack([gt.positions[[0, 1, 2, 4, 5, 6, 7]], [[2.5, 0.05, 0.0]]])  # plant 13 missed, clutter
    est = EstimatedStructure(np.arange(8), pos, None, {0: {0, 1, 2, 7}, 1: {3, 4, 5, 6}}, {0: (0, 1)},
                             {0: {"rows": [0], "lines": [0, 1]}})
    m = structure_metrics(est, gt, radius=0.3)
    assert m["matched_plants"] == 7  # the clutter point lies 0.45 m from plant 12, beyond 0.3
    assert m["lines"]["precision"] == pytest.approx((3 / 4 + 1) / 2)  # the clutter point lowers precision
    assert m["lines"]["recall"] == 1.0  # recall over the detected plants (the miss counts in % found)
    assert m["rows"]["precision"] == pytest.approx(7 / 8) and m["rows"]["recall"] == 1.0
    assert m["sections"]["exact"]
    assert m["objects"]["found"] == pytest.approx(100 * 7 / 8)
    # a section mixing two true sections is not exact
    doc = truth_doc()
    doc["sections"] = [{"id": 0, "rows": [], "lines": [0]}, {"id": 1, "rows": [], "lines": [1]}]
    assert not structure_metrics(est, from_dict(doc), radius=0.3)["sections"]["exact"]


def test_evaluate_reads_the_scene_graph_json():
    gt = from_dict(truth_doc())
    plants = SurveyPlants(gt.positions, [f"P{k}" for k in range(8)], ["grape"] * 8, None, [])
    graph, _ = build_graph(plants)
    m = evaluate(json_io.to_json(graph), truth_doc(), radius=0.2)
    assert m["lines"]["precision"] == m["lines"]["recall"] == 1.0
    assert m["rows"]["precision"] == m["rows"]["recall"] == 1.0
    assert m["sections"]["exact"] and m["objects"]["found"] == m["objects"]["correct"] == 100.0


def test_bad_truth_is_named():
    with pytest.raises(ValueError, match="schema"):
        from_dict({"schema": "other"})
    with pytest.raises(ValueError, match="malformed"):
        from_dict({"schema": "osiris_ground_truth/1", "plants": [{"id": 1}]})


def test_evaluate_cli_prints_json_last(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    gt = from_dict(truth_doc())
    graph, _ = build_graph(SurveyPlants(gt.positions, [f"P{k}" for k in range(8)], [None] * 8, None, []))
    json_io.save(graph, tmp_path / "g.json")
    (tmp_path / "t.json").write_text(json.dumps(truth_doc()))
    script = Path(__file__).resolve().parents[1] / "scripts" / "evaluate.py"
    r = subprocess.run([sys.executable, str(script), "--graph", str(tmp_path / "g.json"), "--truth",
                        str(tmp_path / "t.json")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["lines"]["recall"] == 1.0 and m["objects"]["found"] == 100.0  # unknown crop: any plant
    bad = subprocess.run([sys.executable, str(script), "--graph", str(tmp_path / "t.json"), "--truth",
                          str(tmp_path / "t.json")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "osiris_scene_graph/1" in bad.stderr
