"""Restricting a ground truth to what a drive observed."""

from __future__ import annotations

import numpy as np

from osiris_ros.eval.observed import observed_truth


def _truth() -> dict:
    plants = [{"id": i, "position": [float(i), 0.0, 0.5], "bbox_min": [i - 0.3, -0.3, 0.0],
               "bbox_max": [i + 0.3, 0.3, 1.0], "crop": "berry", "line": i // 5, "section": 0}
              for i in range(10)]
    lines = [{"id": 0, "points": [[0, 0], [4, 0]], "crop": "berry", "section": 0, "plants": [0, 1, 2, 3, 4]},
             {"id": 1, "points": [[5, 0], [9, 0]], "crop": "berry", "section": 0, "plants": [5, 6, 7, 8, 9]}]
    rows = [{"id": 0, "lines": [0, 1], "centerline": [[0, 1], [9, 1]], "width": 3.0, "section": 0}]
    sections = [{"id": 0, "crop": "berry", "rows": [0], "lines": [0, 1], "polygon": []}]
    return {"schema": "osiris_ground_truth/1", "plants": plants, "lines": lines, "rows": rows,
            "sections": sections}


def test_only_well_seen_plants_lines_and_their_rows_remain() -> None:
    # 50 produce vertices in plants 0..5, 3 in plant 6: plant 6 was glimpsed, not observed.
    pts = [np.tile([i, 0.0, 0.5], (50, 1)) for i in range(6)] + [np.tile([6, 0.0, 0.5], (3, 1))]
    observed = observed_truth(_truth(), np.concatenate(pts), min_vertices=40, min_line_plants=4)
    assert [p["id"] for p in observed["plants"]] == [0, 1, 2, 3, 4, 5]
    assert [(ln["id"], ln["plants"]) for ln in observed["lines"]] == [(0, [0, 1, 2, 3, 4])]
    assert observed["rows"] == []  # line 1 has a single observed plant
    assert [(s["rows"], s["lines"]) for s in observed["sections"]] == [([], [0])]


def test_nothing_seen_leaves_an_empty_truth() -> None:
    observed = observed_truth(_truth(), np.zeros((0, 3)), min_vertices=40, min_line_plants=4)
    assert observed["plants"] == observed["lines"] == observed["rows"] == observed["sections"] == []
