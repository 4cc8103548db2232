"""The plant-map test beds of the line comparison (osiris_ros/reasoning/testbeds.py): the synthetic
farms have the structure issue 11 describes, and the perturbations do what they say."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from osiris_ros.eval.ground_truth import from_dict
from osiris_ros.reasoning.testbeds import blueberry_truth, perturbed_case, profile_truth, vineyard_truth

ROOT = Path(__file__).resolve().parents[1]


def _line_x(gt, lid):
    return np.sort(gt.positions[np.isin(gt.plant_ids, list(gt.lines[lid])), 0])


def test_blueberry_farm_structure():
    gt = from_dict(blueberry_truth(np.random.default_rng(0)))
    assert len(gt.lines) == 10 and len(gt.sections) == 2 and len(gt.rows) == 8
    for lid in gt.lines:
        x = _line_x(gt, lid)
        assert 133 <= len(x) <= 222
        assert 0.74 <= np.diff(x).min() and np.diff(x).max() <= 1.22
    widths = sorted(r["width"] for r in gt.doc["rows"])
    assert 3.0 <= widths[0] and widths[-1] <= 3.3


def test_vineyard_farm_has_in_row_gaps_and_a_shared_alley():
    gt = from_dict(vineyard_truth(np.random.default_rng(0)))
    assert len(gt.plant_ids) == 467 and len(gt.lines) == 14 and len(gt.sections) == 2
    ends = {}
    for lid in gt.lines:
        x = _line_x(gt, lid)
        steps = np.diff(x)
        assert np.all((steps < 1.31) | ((steps > 4.9) & (steps < 8.4)))  # vines or a 5-7 m gap
        y = round(float(gt.positions[np.isin(gt.plant_ids, list(gt.lines[lid])), 1].mean()))
        ends.setdefault(y, []).append((x.min(), x.max()))
    assert len(ends) == 7
    for pieces in ends.values():  # each of the 7 lines: two planting lines across a ~13 m alley
        (_, a1), (b0, _) = sorted(pieces)
        assert 12.9 < b0 - a1 < 14.4


def test_profile_truth_and_hard_case():
    doc = profile_truth(ROOT / "config" / "farms" / "demo.yaml")
    gt = from_dict(doc)
    assert len(gt.lines) == 9 and len(gt.sections) == 2 and len(gt.rows) == 7
    bent, pp = perturbed_case(doc, "hard_bent", 0)
    moved = np.linalg.norm(bent.positions[:, :2] - gt.positions[:, :2], axis=1)
    assert 0.95 < moved.max() <= 1.0 + 1e-9  # the 1 m bend
    true = pp.source >= 0
    assert abs(true.sum() / len(gt.plant_ids) - 0.7) < 0.1  # 30 % dropped
    assert (~true).sum() == round(0.2 * len(gt.plant_ids))  # 20 % clutter
    src = bent.positions[np.searchsorted(bent.plant_ids, pp.source[true]), :2]
    assert 0.2 < np.std(pp.positions[true, :2] - src) < 0.3  # 0.25 m noise


def test_compare_line_methods_averages_search_seeds_and_pairs_runs(tmp_path, capsys):
    """scripts/compare_line_methods.py runs every perturbation seed with every search seed, gives the
    standard error of the mean recall, and --against pairs the runs of a saved table (a table against
    itself: every change 0 with standard error 0)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("compare_line_methods",
                                                  ROOT / "scripts" / "compare_line_methods.py")
    cmp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cmp)
    saved = tmp_path / "run.json"
    args = ["--farms", "riseholme", "--cases", "hard", "--seeds", "0", "--search-seeds", "0", "1", "2",
            "--methods", "coral", "ransac"]
    assert cmp.main([*args, "--save", str(saved)]) == 0
    table = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    runs = json.loads(saved.read_text())["runs"]
    coral = runs["riseholme/hard/coral"]
    assert [(r["seed"], r["search_seed"]) for r in coral] == [(0, 0), (0, 1), (0, 2)]
    recall = [r["lines_r"] for r in coral]
    assert len(set(recall)) > 1  # the search seed moves a hard run's result
    cell = table[0]["coral"]
    assert cell["runs"] == 3 and abs(cell["lines_r"] - np.mean(recall)) < 1e-12
    assert abs(cell["lines_r_se"] - np.std(recall, ddof=1) / np.sqrt(3)) < 1e-12
    assert len({r["lines_r"] for r in runs["riseholme/hard/ransac"]}) > 1  # RANSAC draws with the seed too
    assert cmp.main([*args, "--against", str(saved)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    change = json.loads(out[-1])[0]["coral"]["change"]
    assert change["pairs"] == 3 and change["lines_r"] == 0.0 and change["lines_r_se"] == 0.0
    assert any(line.split()[0] == "change" for line in out)


def test_line_precision_bound_at_the_target_recall(capsys):
    """scripts/line_precision_bound.py on the Riseholme hard case (seeds 0-2): the 3-sigma oracle of
    compare_line_methods has recall 1; at recall 0.95 a band about the true lines reaches less than
    0.95 precision (20 % clutter inside the band counts against each line), knowing every planting
    site more, and one detection per known site the most; every grouping reaches the recall."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("line_precision_bound",
                                                  ROOT / "scripts" / "line_precision_bound.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--farms", "riseholme", "--seeds", "0", "1", "2"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])[0]
    assert row["3sig"][1] == 1.0
    assert all(row[k][1] >= 0.95 for k in ("band", "disc", "site1"))
    assert row["3sig"][0] < row["band"][0] < 0.95
    assert row["band"][0] <= row["disc"][0] < row["site1"][0]
    assert 0.4 <= row["band"][2] <= 0.6  # ~2 sigma of the 0.25 m noise
