"""The part of a ground truth a run could have built: what the camera actually saw.

A 30 s drive sees only part of a farm, so scoring against the whole farm mixes the quality of the
graph with the coverage of the drive. Observed, here:

- a plant: the produce surface seen inside its true bounding box covers the clustering's smallest
  plant, ``min_plant_area`` m² of surface (``ClusteringConfig.min_vertices``: the same rule as the
  clustering's, so fewer and no pipeline could report it, whatever the voxel size). The surface
  seen is the truth's in view of the keyframes (exact depth: ``eval/mapping.py`` VisiblePlants),
  so that every perception of one bag is scored against the same plants; a pipeline fed the
  simulator's exact inputs may pass its own final produce vertices instead (:class:`FinalVertices`);
- a planting line: at least ``min_line_plants`` observed plants (the reasoning's minimum line
  support: a line seen by one or two plants cannot be told from clutter); it keeps those plants. An
  observed plant of a line that is not observed stays a plant, on no line;
- a row: both of its lines observed; a section: some observed line, keeping its observed rows/lines.

Print both this and the whole-farm score: the first says how right the graph is, the second how
much of the farm it covers.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


class FinalVertices:
    """The last state of every mesh vertex of a run, from its vertex updates in order (id, position,
    label; a vertex that left the surface comes last with label 0)."""

    def __init__(self) -> None:
        self._points: dict[int, np.ndarray] = {}
        self._labels: dict[int, int] = {}

    def add(self, ids: np.ndarray, points: np.ndarray, labels: np.ndarray) -> None:
        ids = np.asarray(ids).reshape(-1).tolist()
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self._points.update(zip(ids, points, strict=True))
        self._labels.update(zip(ids, np.asarray(labels).reshape(-1).tolist(), strict=True))

    def points(self, labels: Iterable[int]) -> np.ndarray:
        """(n, 3) final positions of the vertices whose final label is one of ``labels``."""
        wanted = set(int(x) for x in labels)
        pts = [self._points[i] for i, lab in self._labels.items() if lab in wanted]
        return np.array(pts, dtype=np.float64).reshape(-1, 3)


def observed_truth(truth: dict, produce_points: np.ndarray, min_vertices: int, min_line_plants: int) -> dict:
    """``truth`` (an ``osiris_ground_truth/1`` document) restricted to what was observed.

    ``produce_points``: the produce surface seen, one point per voxel (VisiblePlants, or a run's own
    vertices, each once: :class:`FinalVertices`);
    ``min_vertices``: the clustering's smallest plant in vertices (``ClusteringConfig.min_vertices``)."""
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
    plants = [p if p.get("line") in line_ids else {**p, "line": None} for p in plants]
    rows = [r for r in truth["rows"] if set(r["lines"]) <= line_ids]
    row_ids = {r["id"] for r in rows}
    sections = [
        {**s, "rows": [r for r in s["rows"] if r in row_ids],
         "lines": [k for k in s["lines"] if k in line_ids]}
        for s in truth["sections"]
        if line_ids & set(s["lines"])
    ]
    return {**truth, "plants": plants, "lines": lines, "rows": rows, "sections": sections}


def headline_metrics(observed: dict, whole_farm: dict) -> dict:
    """A run's figures, each against the truth it can be asked of (both :func:`metrics.evaluate`
    results of one graph): what it *found* -- plants found, lines and rows recall, sections -- of the
    observed part, since no run finds what the camera did not see; what it got *right* -- plants
    correct and distinct, lines and rows precision -- against the whole farm, since an estimate of a
    real plant is right whether or not the observed part holds it (the paper's % correct: estimates
    that are real objects). The observed part is computed at the keyframes' spacing and the mapping
    also integrates the views between keyframes, which see plants that part leaves out."""
    right = ("correct", "distinct", "n_one_to_one")
    out = {"objects": {**observed["objects"], **{k: whole_farm["objects"][k] for k in right}}}
    for key in ("lines", "rows"):
        out[key] = {**observed[key], "precision": whole_farm[key]["precision"]}
    out["sections"] = observed["sections"]
    return out
