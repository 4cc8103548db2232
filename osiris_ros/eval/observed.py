"""The part of a ground truth a run could have built: what the camera actually saw.

A 30 s drive sees only part of a farm, so scoring against the whole farm mixes the quality of the
graph with the coverage of the drive. Observed, here:

- a plant: at least ``min_vertices`` of the run's produce-labelled vertices lie inside its true
  bounding box (the clustering's minimum object size: fewer and no pipeline could report it);
- a planting line: at least ``min_line_plants`` observed plants (the reasoning's minimum line
  support: a line seen by one or two plants cannot be told from clutter); it keeps those plants;
- a row: both of its lines observed; a section: some observed line, keeping its observed rows/lines.

Print both this and the whole-farm score: the first says how right the graph is, the second how
much of the farm it covers.
"""

from __future__ import annotations

import numpy as np


def observed_truth(truth: dict, produce_points: np.ndarray, min_vertices: int, min_line_plants: int) -> dict:
    """``truth`` (an ``osiris_ground_truth/1`` document) restricted to what was observed."""
    points = np.asarray(produce_points, dtype=np.float64).reshape(-1, 3)
    plants = []
    for p in truth["plants"]:
        inside = np.all((points >= p["bbox_min"]) & (points <= p["bbox_max"]), axis=1)
        if inside.sum() >= min_vertices:
            plants.append(p)
    seen = {p["id"] for p in plants}
    lines = []
    for line in truth["lines"]:
        kept = [i for i in line["plants"] if i in seen]
        if len(kept) >= min_line_plants:
            lines.append({**line, "plants": kept})
    line_ids = {ln["id"] for ln in lines}
    rows = [r for r in truth["rows"] if set(r["lines"]) <= line_ids]
    row_ids = {r["id"] for r in rows}
    sections = [
        {**s, "rows": [r for r in s["rows"] if r in row_ids],
         "lines": [k for k in s["lines"] if k in line_ids]}
        for s in truth["sections"]
        if line_ids & set(s["lines"])
    ]
    return {**truth, "plants": plants, "lines": lines, "rows": rows, "sections": sections}
