"""The paper's metrics (IV-B): objects % found / % correct, lines/rows precision-recall (Eq. 2).

Objects (IV-B-1, after Hydra): "% found" is the share of ground-truth objects that have an estimated
object with the same label within ``radius``; "% correct" the share of estimated objects that have
a ground-truth object with the same label within ``radius``. Both count a plant estimated twice
(a bush split in two objects) as found once and correct twice, so "% distinct" adds the share of
estimated objects that a one-to-one matching within ``radius`` pairs with a true object
(:func:`one_to_one`): 100 % when every estimate is a different real plant.

Lines, rows, sections (IV-B-2/3, Eq. 2, adapted from room detection): every structure is a set of
plants.  An estimated line is the set of plants assigned to it; an estimated row is the union of its
two lines' plants; a section the union of its lines' plants.  Each estimated plant stands for the
nearest ground-truth plant within ``radius`` (as a voxel stands for the area it lies in, in the
paper's voxel sets); an estimated plant without one (clutter) stays a distinct element of its sets,
so it lowers precision.  Ground-truth sets are
restricted to the plants that were detected (matched), so line/row figures measure the grouping
itself and plant detection is measured by % found.  Then::

    precision = mean_{l_e} max_{l_g} |l_g & l_e| / |l_e|,   recall = mean_{l_g} max_{l_e} |l_e & l_g| / |l_g|

Sections are "exact" when the estimated sections partition the plants they hold exactly as the true
sections do: one estimated section per true section, each holding plants of that section only
(plants on no line are left out, they count against line recall instead).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from osiris_ros.semantics import PRODUCE_IDS

from .ground_truth import GroundTruth, from_dict

UNKNOWN_CROP = "plant"
"""Label of an estimated produce object whose crop is unknown: compatible with any ground-truth crop."""


@dataclass
class EstimatedStructure:
    """Estimated plants and the plant sets of lines, rows and sections (ids of estimated plants)."""

    plant_ids: np.ndarray
    positions: np.ndarray
    labels: list | None
    lines: dict[int, set[int]]
    rows: dict[int, tuple[int, int]]
    sections: dict[int, dict]

    @classmethod
    def from_scene(cls, structure, positions: np.ndarray, ids: np.ndarray | None = None,
                   labels: list | None = None) -> EstimatedStructure:
        """From a :class:`osiris_ros.reasoning.scene.SceneStructure` and the arrays it was computed from."""
        pos = np.asarray(positions, float)
        ids = np.arange(len(pos)) if ids is None else np.asarray(ids)
        lines = {ln.id: {int(ids[i]) for i in ln.plants} for ln in structure.lines}
        rows = {r.id: r.lines for r in structure.rows}
        sections = {s.id: {"rows": list(s.rows), "lines": list(s.lines), "crop": s.crop}
                    for s in structure.sections}
        return cls(plant_ids=ids, positions=pos, labels=labels, lines=lines, rows=rows, sections=sections)

    @classmethod
    def from_graph(cls, doc: dict) -> EstimatedStructure:
        """From an ``osiris_scene_graph/1`` JSON document (read with :mod:`osiris_ros.graph.reader`).

        A plant's label is its crop name, else ``UNKNOWN_CROP`` for a produce class (semantic ids
        3/4), else its semantic id; a section's lines are the lines of its rows."""
        from osiris_ros.graph.reader import GraphReader

        g = GraphReader(doc)
        plants = sorted(g.ids("plants"))
        pos = np.array([g.position(p) for p in plants], dtype=float).reshape(-1, 3)
        labels = []
        for p in plants:
            a = g.attrs(p)
            crop, sem = a.get("crop") or "", int(a.get("label", 3))
            labels.append(crop or (UNKNOWN_CROP if sem in PRODUCE_IDS else sem))
        lines = {ln: set(g.plants_of_line(ln)) for ln in g.ids("lines")}
        rows = {}
        for r in g.ids("rows"):
            ls = sorted(g.lines_of_row(r))
            if len(ls) == 2:
                rows[r] = (ls[0], ls[1])
        sections = {}
        for s in g.ids("sections"):
            rs = sorted(g.rows_of_section(s))
            sections[s] = {"rows": rs, "lines": sorted({ln for r in rs for ln in g.lines_of_row(r)}),
                           "crop": g.attrs(s).get("crop") or None}
        return cls(plant_ids=np.array(plants, dtype=np.int64), positions=pos, labels=labels, lines=lines,
                   rows=rows, sections=sections)


def object_metrics(est_pos: np.ndarray, gt_pos: np.ndarray, radius: float,
                   est_labels: list | None = None, gt_labels: list | None = None,
                   compatible: Callable[[object, object], bool] | None = None) -> dict:
    """% found and % correct (0..100) within ``radius`` (3D distance), label-aware when labels are
    given: ``compatible(est_label, gt_label)`` (default equality) decides a correct label."""
    same = compatible or (lambda e, g: e == g)
    est_pos = np.asarray(est_pos, float).reshape(-1, 3)
    gt_pos = np.asarray(gt_pos, float).reshape(-1, 3)

    def share(src, dst, ok_pair) -> float:
        if len(src) == 0 or len(dst) == 0:
            return 0.0
        hits = cKDTree(dst).query_ball_point(src, r=radius)
        return 100.0 * float(np.mean([any(ok_pair(i, j) for j in h) for i, h in enumerate(hits)]))

    labelled = est_labels is not None and gt_labels is not None
    unique = one_to_one(est_pos, gt_pos, radius)
    return {"found": share(gt_pos, est_pos, lambda g, e: not labelled or same(est_labels[e], gt_labels[g])),
            "correct": share(est_pos, gt_pos, lambda e, g: not labelled or same(est_labels[e], gt_labels[g])),
            "distinct": 100.0 * unique / len(est_pos) if len(est_pos) else 0.0,
            "n_gt": len(gt_pos), "n_est": len(est_pos), "n_one_to_one": unique, "radius": radius}


def one_to_one(est_pos: np.ndarray, gt_pos: np.ndarray, radius: float) -> int:
    """Pairs of a one-to-one matching of estimates to true objects within ``radius``, nearest pairs
    first (greedy). % correct counts a plant estimated twice (a bush split in two objects) twice;
    ``distinct`` = this count over the estimates counts it once, so it also measures over-splitting."""
    if len(est_pos) == 0 or len(gt_pos) == 0:
        return 0
    pairs = cKDTree(est_pos).sparse_distance_matrix(cKDTree(gt_pos), radius, output_type="ndarray")
    used_est, used_gt = set(), set()
    for k in np.argsort(pairs["v"], kind="stable"):
        i, j = int(pairs["i"][k]), int(pairs["j"][k])
        if i not in used_est and j not in used_gt:
            used_est.add(i)
            used_gt.add(j)
    return len(used_est)


def match_plants(est_pos: np.ndarray, gt_pos: np.ndarray, radius: float) -> dict[int, int]:
    """Estimated index -> index of the nearest ground-truth plant within ``radius`` (several
    estimates of one plant, e.g. a bush split in two objects, map to the same plant)."""
    if len(est_pos) == 0 or len(gt_pos) == 0:
        return {}
    d, j = cKDTree(gt_pos).query(est_pos, k=1, distance_upper_bound=radius)
    return {int(i): int(j[i]) for i in np.flatnonzero(np.isfinite(d))}


def set_precision_recall(est_sets: list[set], gt_sets: list[set]) -> tuple[float, float]:
    """Eq. 2 over lists of sets (empty sets are ignored)."""
    est_sets = [s for s in est_sets if s]
    gt_sets = [s for s in gt_sets if s]
    if not est_sets or not gt_sets:
        return 0.0, 0.0
    prec = np.mean([max(len(g & e) for g in gt_sets) / len(e) for e in est_sets])
    rec = np.mean([max(len(e & g) for e in est_sets) / len(g) for g in gt_sets])
    return float(prec), float(rec)


def structure_metrics(est: EstimatedStructure, gt: GroundTruth, radius: float = 0.5) -> dict:
    """Objects, lines, rows and sections metrics of ``est`` against ``gt`` (see module docstring)."""
    est_xyz = _xyz(est.positions)
    gt_xyz = _xyz(gt.positions)
    match = match_plants(est_xyz[:, :2], gt_xyz[:, :2], radius)
    # Element of an estimated set: the matched GT plant id, or a unique negative token for clutter.
    token = {int(est.plant_ids[i]): (int(gt.plant_ids[match[i]]) if i in match else -1 - int(i))
             for i in range(len(est.plant_ids))}
    detected = {int(gt.plant_ids[g]) for g in match.values()}

    def est_set(pids) -> set[int]:
        return {token[p] for p in pids if p in token}

    e_lines = {k: est_set(v) for k, v in est.lines.items()}
    e_rows = [e_lines.get(a, set()) | e_lines.get(b, set()) for a, b in est.rows.values()]
    e_secs = [set().union(*(e_lines.get(k, set()) for k in s["lines"])) for s in est.sections.values()]
    g_lines = [v & detected for v in gt.lines.values()]
    g_rows = [gt.row_plants(r) & detected for r in gt.rows]
    g_secs = [gt.section_plants(s) & detected for s in gt.sections]
    lp, lr = set_precision_recall(list(e_lines.values()), g_lines)
    rp, rr = set_precision_recall(e_rows, g_rows)
    sp_, sr = set_precision_recall(e_secs, g_secs)
    exact = _same_partition([{x for x in s if x >= 0} for s in e_secs], g_secs)
    obj = object_metrics(est_xyz, gt_xyz, radius, est.labels, None if est.labels is None else gt.crops,
                         compatible=_same_plant)
    return {
        "objects": obj,
        "lines": {"precision": lp, "recall": lr, "n_est": len(e_lines), "n_gt": len(g_lines)},
        "rows": {"precision": rp, "recall": rr, "n_est": len(e_rows), "n_gt": len(g_rows)},
        "sections": {"precision": sp_, "recall": sr, "exact": bool(exact), "n_est": len(e_secs),
                     "n_gt": len(g_secs)},
        "matched_plants": len(match),
    }


def evaluate(graph_doc: dict, truth_doc: dict, radius: float = 0.5) -> dict:
    """All metrics of a scene-graph JSON document against a ground-truth JSON document."""
    return structure_metrics(EstimatedStructure.from_graph(graph_doc), from_dict(truth_doc), radius)


def _same_partition(est: list[set], gt: list[set]) -> bool:
    """One-to-one correspondence of the non-empty sets of ``est`` to those of ``gt`` by inclusion."""
    est = [e for e in est if e]
    gt = [g for g in gt if g]
    if len(est) != len(gt):
        return False
    owner = [[k for k, g in enumerate(gt) if e <= g] for e in est]
    return all(len(o) == 1 for o in owner) and len({o[0] for o in owner}) == len(gt)


def _same_plant(est_label, gt_crop) -> bool:
    return est_label == gt_crop or est_label == UNKNOWN_CROP


def _xyz(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"positions: expected (N, 2) or (N, 3), got shape {p.shape}")
    return p if p.shape[1] == 3 else np.column_stack([p, np.zeros(len(p))])
