"""Plant-map test beds for the line / row / section reasoning (issue 11): ground-truth documents of
synthetic farms and of the simulator's farm profiles, and the perturbations of a detected plant map
(position noise, dropped plants, clutter, a bend of the rows).

* :func:`blueberry_truth`: 2 blocks x 5 planting lines of 133-222 bushes 0.74-1.22 m apart, lines
  3.0-3.3 m apart, the blocks side by side 7 m apart (two sections);
* :func:`vineyard_truth`: 467 vines on 7 lines 3.0 m apart, vines 1.1-1.3 m apart, missing vines
  leaving 5-7 m gaps inside the lines and a 13 m cross alley shared by every line (two sections of
  7 lines each);
* :func:`profile_truth`: the plants of a ``config/farms/*.yaml`` profile from the simulator's layout
  (``osiris_ros.sim.layout``, the same plants as ``generate_farm`` without building the meshes).

All documents are ``osiris_ground_truth/1`` (``osiris_ros.eval.ground_truth``); consecutive lines of
one section form its rows.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from osiris_ros.eval.ground_truth import GroundTruth, PerturbedPlants, from_dict, perturb_plants


def truth_document(lines: list[np.ndarray], line_section: list[int], crop: str, farm: str) -> dict:
    """Ground truth of planting ``lines`` ((M_k, 2) plant positions each) grouped in sections; the
    lines of a section must be given in lateral order (consecutive lines form its rows)."""
    plants, doc_lines, rows, sections = [], [], [], {}
    for lid, (pts, sec) in enumerate(zip(lines, line_section, strict=True)):
        ids = []
        for p in np.asarray(pts, float):
            ids.append(len(plants))
            plants.append({"id": len(plants), "position": [float(p[0]), float(p[1]), 0.0], "crop": crop,
                           "line": lid, "section": int(sec)})
        doc_lines.append({"id": lid, "points": [], "crop": crop, "section": int(sec), "plants": ids})
        sections.setdefault(int(sec), []).append(lid)
    doc_sections = []
    for sec, lids in sections.items():
        rids = []
        for a, b in zip(lids[:-1], lids[1:], strict=True):
            rids.append(len(rows))
            width = float(abs(np.asarray(lines[b])[:, 1].mean() - np.asarray(lines[a])[:, 1].mean()))
            rows.append({"id": len(rows), "lines": [a, b], "centerline": [], "width": width, "section": sec})
        doc_sections.append({"id": sec, "crop": crop, "rows": rids, "lines": lids, "polygon": []})
    return {"schema": "osiris_ground_truth/1", "frame": "local", "farm": farm, "plants": plants,
            "lines": doc_lines, "rows": rows, "sections": doc_sections, "lanes": [], "posts": []}


def _line(rng: np.random.Generator, n: int, spacing: tuple[float, float], x0: float, y: float) -> np.ndarray:
    x = x0 + np.r_[0.0, np.cumsum(rng.uniform(*spacing, n - 1))]
    return np.column_stack([x, np.full(n, y)])


def blueberry_truth(rng: np.random.Generator) -> dict:
    """2 blocks x 5 lines of 133-222 bushes 0.74-1.22 m apart, lines 3.0-3.3 m apart, 7 m between blocks."""
    lines, secs = [], []
    y = 0.0
    for block in range(2):
        for k in range(5):
            if k:
                y += rng.uniform(3.0, 3.3)
            lines.append(_line(rng, int(rng.integers(133, 223)), (0.74, 1.22), rng.uniform(-2, 2), y))
            secs.append(block)
        y += 7.0
    return truth_document(lines, secs, "blueberry", "blueberry")


def vineyard_truth(rng: np.random.Generator, n_vines: int = 467, n_lines: int = 7,
                   alley: float = 13.0) -> dict:
    """``n_vines`` vines on ``n_lines`` lines 3.0 m apart, 1.1-1.3 m apart in the line, 1-2 runs
    of missing vines per line leaving 5-7 m gaps, and a cross alley of ``alley`` m shared by all lines:
    the lines on either side of the alley are distinct planting lines of two sections."""
    per_line = np.full(n_lines, n_vines // n_lines)
    per_line[: n_vines - per_line.sum()] += 1
    start = 0.55 * float(per_line.mean()) * 1.2  # the alley a little past the middle of the lines
    halves: list[list[np.ndarray]] = [[], []]
    for k in range(n_lines):
        a0 = start + rng.uniform(-0.3, 0.3)
        x, pos = [], rng.uniform(-0.5, 0.5)
        while len(x) < per_line[k] + 9:
            x.append(pos)
            pos += rng.uniform(1.1, 1.3)
            if x[-1] < a0 <= pos:
                pos = a0 + alley
        x = np.array(x)
        for _ in range(int(rng.integers(1, 3))):  # missing vines: a 5-7 m gap inside the line
            gap = rng.uniform(5.0, 7.0)
            for _ in range(50):
                i = int(rng.integers(2, len(x) - 6))
                j = int(np.searchsorted(x, x[i] + gap))
                if j < len(x) - 2 and x[j] - x[i] < gap + 1.3 and not (x[i] < a0 + alley and x[j] > a0):
                    x = np.r_[x[: i + 1], x[j:]]
                    break
        x = x[: per_line[k]]
        pts = np.column_stack([x, np.full(len(x), 3.0 * k)])
        halves[0].append(pts[x < a0])
        halves[1].append(pts[x >= a0])
    lines = [p for h in halves for p in h if len(p)]
    secs = [s for s, h in enumerate(halves) for p in h if len(p)]
    return truth_document(lines, secs, "grape", "vineyard")


def profile_truth(profile_path: str | Path) -> dict:
    """Ground truth (farm frame) of a simulator farm profile's plants, lines, rows and sections."""
    from osiris_ros.sim.layout import Ground, make_layout
    from osiris_ros.sim.profile import load_profile

    profile = load_profile(Path(profile_path))
    rng = np.random.default_rng(profile.seed)  # the same draws as osiris_ros.sim.farm.generate_farm
    g = profile.ground
    ground = Ground(g.slope, g.undulation, g.undulation_wavelength, rng.uniform(0, 2 * np.pi, 4))
    lay = make_layout(profile, ground, rng)
    lines = [np.array([p.base[:2] for p in lay.plants if p.line == ln["id"]]).reshape(-1, 2)
             for ln in lay.lines]
    keep = [k for k, p in enumerate(lines) if len(p)]
    return truth_document([lines[k] for k in keep], [lay.lines[k]["section"] for k in keep],
                          next(iter(profile.crops)), profile.name)


def riseholme_truth(names: list[str], positions: np.ndarray) -> dict:
    """Ground truth of the Riseholme vineyard survey from the vine ids ROWrrVINEnn: the file's "row" is
    a planting line of 12 vines; the robot rows are the 9 lanes between consecutive lines; one section."""
    lines: dict[int, list[int]] = {}
    plants = []
    for k, (name, p) in enumerate(zip(names, positions, strict=True)):
        m = re.fullmatch(r"ROW(\d+)VINE(\d+)", name)
        if not m:
            raise ValueError(f"Riseholme plant id {name!r}: expected ROWrrVINEnn")
        ln = int(m.group(1))
        lines.setdefault(ln, []).append(k)
        plants.append({"id": k, "position": [float(v) for v in p], "crop": "grape", "line": ln, "section": 0})
    ids = sorted(lines)
    return {"schema": "osiris_ground_truth/1", "frame": "local", "farm": "riseholme", "plants": plants,
            "lines": [{"id": i, "points": [], "crop": "grape", "section": 0, "plants": lines[i]}
                      for i in ids],
            "rows": [{"id": r, "lines": [a, b], "centerline": [], "width": 2.47, "section": 0}
                     for r, (a, b) in enumerate(zip(ids[:-1], ids[1:], strict=True))],
            "sections": [{"id": 0, "crop": "grape", "rows": list(range(len(ids) - 1)), "lines": ids,
                          "polygon": []}],
            "lanes": [], "posts": []}


def bend(gt: GroundTruth, amplitude: float, ratio: float = 0.0) -> GroundTruth:
    """The same farm with every row bent sideways by ``amplitude`` m plus ``ratio`` x the farm's
    extent along the rows: a half sine along the rows' direction (the median direction of the true
    lines) over the farm's extent, applied to every plant."""
    pos = gt.positions.copy()
    if (amplitude == 0 and ratio == 0) or len(pos) < 2:
        return gt
    dirs = []
    for members in gt.lines.values():
        xy = pos[np.isin(gt.plant_ids, list(members)), :2]
        if len(xy) >= 2:
            c = xy - xy.mean(axis=0)
            v = np.linalg.eigh(c.T @ c)[1][:, 1]
            dirs.append(v if v[0] >= 0 else -v)
    d = np.median(np.array(dirs), axis=0) if dirs else np.array([1.0, 0.0])
    d /= np.linalg.norm(d)
    n = np.array([-d[1], d[0]])
    t = pos[:, :2] @ d
    s = (t - t.min()) / max(float(np.ptp(t)), 1e-9)
    amplitude = amplitude + ratio * float(np.ptp(t))
    pos[:, :2] += np.outer(amplitude * np.sin(np.pi * s), n)
    return GroundTruth(plant_ids=gt.plant_ids, positions=pos, crops=gt.crops, lines=gt.lines, rows=gt.rows,
                       sections=gt.sections, doc=gt.doc)


CASES = {
    "clean": {"noise": 0.0, "drop": 0.0, "clutter": 0.0, "bend": 0.0},
    "noisy": {"noise": 0.1, "drop": 0.1, "clutter": 0.05, "bend": 0.0},
    "hard": {"noise": 0.25, "drop": 0.3, "clutter": 0.2, "bend_ratio": 0.005},
    "hard_bent": {"noise": 0.25, "drop": 0.3, "clutter": 0.2, "bend": 1.0},
}
"""The perturbation cases of issue 11: position noise (m), dropped fraction, clutter fraction, bend (m,
plus ``bend_ratio`` x the rows' length).  "hard" bends the rows 1 m per 200 m of row (the issue's
blueberry case: 1 m over its ~200 m rows); "hard_bent" bends every farm 1 m whatever its rows' length
(on the 15-40 m rows of the demo, Riseholme and vineyard profiles a curve of 30-200 m radius)."""


def scored(structure, gt: GroundTruth, pp: PerturbedPlants, match: str = "source") -> dict:
    """Metrics (osiris_ros.eval.metrics) of a reasoned ``structure`` of the detected plants ``pp``.
    ``match="source"``: every detection stands for the plant it was made from and clutter for no
    plant (the grouping alone); ``"radius"``: for the nearest true plant within 0.5 m, as the
    pipeline is scored (at 0.25 m noise ~11 % of detections are farther than that from any plant)."""
    from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics

    pos = scored_positions(gt, pp, match)
    return structure_metrics(EstimatedStructure.from_scene(structure, pos, pp.ids), gt)


def scored_positions(gt: GroundTruth, pp: PerturbedPlants, match: str = "source") -> np.ndarray:
    """The positions detections are scored at (see :func:`scored`): with ``match="source"`` each
    detection at the plant it was made from, clutter far from every plant."""
    pos = pp.positions
    if match == "source":
        pos = pos.copy()
        true = pp.source >= 0
        pos[true] = gt.positions[np.searchsorted(gt.plant_ids, pp.source[true])]
        pos[~true] += 1e6  # clutter matches no plant
    elif match != "radius":
        raise ValueError(f"match: expected 'source' or 'radius', got {match!r}")
    return pos


def perturbed_case(doc: dict, case: str | dict, seed: int) -> tuple[GroundTruth, PerturbedPlants]:
    """(ground truth, detected plants) of ``doc`` under perturbation ``case`` (a name of CASES or a dict)."""
    c = CASES[case] if isinstance(case, str) else case
    gt = bend(from_dict(doc), c.get("bend", 0.0), c.get("bend_ratio", 0.0))
    pp = perturb_plants(gt, np.random.default_rng(seed), noise=c["noise"], drop=c["drop"],
                        clutter=c["clutter"])
    return gt, pp
