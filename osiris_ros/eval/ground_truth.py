"""Load an ``osiris_ground_truth/1`` document (README, "Ground truth format") into arrays and id sets."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCHEMA = "osiris_ground_truth/1"


@dataclass
class GroundTruth:
    """Plants, planting lines, rows and sections of a farm, in the document's frame."""

    plant_ids: np.ndarray
    positions: np.ndarray
    """(N, 3) plant centres."""
    crops: list[str | None]
    lines: dict[int, set[int]]
    """Line id -> plant ids."""
    rows: dict[int, tuple[int, int]]
    """Row id -> its two line ids."""
    sections: dict[int, dict]
    """Section id -> {"crop", "rows": [ids], "lines": [ids]}."""
    doc: dict

    def row_plants(self, row_id: int) -> set[int]:
        a, b = self.rows[row_id]
        return self.lines.get(a, set()) | self.lines.get(b, set())

    def section_plants(self, section_id: int) -> set[int]:
        return set().union(*(self.lines.get(k, set()) for k in self.sections[section_id]["lines"]))


def from_dict(doc: dict, where: str = "ground truth") -> GroundTruth:
    """Validate and convert a ground-truth document (raises ValueError naming what is wrong)."""
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{where}: expected schema {SCHEMA!r}, got {got!r}")
    try:
        plants = doc["plants"]
        ids = np.array([int(p["id"]) for p in plants], dtype=np.int64)
        pos = np.array([[float(v) for v in p["position"]] for p in plants], dtype=float).reshape(-1, 3)
        crops = [p.get("crop") for p in plants]
        lines: dict[int, set[int]] = {int(ln["id"]): set() for ln in doc.get("lines", [])}
        for ln in doc.get("lines", []):
            lines[int(ln["id"])].update(int(i) for i in ln.get("plants", []))
        for p in plants:
            if p.get("line") is not None and int(p["line"]) >= 0:
                lines.setdefault(int(p["line"]), set()).add(int(p["id"]))
        rows = {int(r["id"]): (int(r["lines"][0]), int(r["lines"][1])) for r in doc.get("rows", [])}
        sections = {int(s["id"]): {"crop": s.get("crop"), "rows": [int(x) for x in s.get("rows", [])],
                                   "lines": [int(x) for x in s.get("lines", [])]}
                    for s in doc.get("sections", [])}
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"{where}: malformed {SCHEMA} document ({exc!r})") from exc
    return GroundTruth(plant_ids=ids, positions=pos, crops=crops, lines=lines, rows=rows, sections=sections,
                       doc=doc)


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Read ``ground_truth.json``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read ground truth JSON ({exc})") from exc
    return from_dict(doc, str(path))


@dataclass
class PerturbedPlants:
    """A plant detection set simulated from ground truth."""

    positions: np.ndarray
    ids: np.ndarray
    """Estimated-plant ids (0..M-1)."""
    crops: list[str | None]
    source: np.ndarray
    """Ground-truth plant id per estimated plant, ``-1`` for clutter."""


def perturb_plants(gt: GroundTruth, rng: np.random.Generator, noise: float = 0.1, drop: float = 0.1,
                   clutter: float = 0.05, margin: float = 1.0) -> PerturbedPlants:
    """Ground-truth plants with isotropic horizontal Gaussian noise ``noise`` (m), a fraction ``drop``
    removed and ``clutter`` x N false plants uniform over the plants' bounding box (+ ``margin``)."""
    n = len(gt.plant_ids)
    keep = rng.random(n) >= drop
    pos = gt.positions[keep].copy()
    pos[:, :2] += rng.normal(0.0, noise, (len(pos), 2))
    n_c = int(round(clutter * n))
    lo = gt.positions.min(axis=0) - [margin, margin, 0.0]
    hi = gt.positions.max(axis=0) + [margin, margin, 0.0]
    cl = rng.uniform(lo, hi, (n_c, 3))
    crops = [gt.crops[i] for i in np.flatnonzero(keep)] + [None] * n_c
    src = np.r_[gt.plant_ids[keep], np.full(n_c, -1)]
    return PerturbedPlants(positions=np.vstack([pos, cl]), ids=np.arange(len(pos) + n_c), crops=crops,
                           source=src)
