#!/usr/bin/env python3
"""What lines precision (Eq. 2 over plant sets) a grouping can reach at a given lines recall when the
plant map holds clutter -- the ceiling behind the hard case's precision target (issue 11).

    scripts/line_precision_bound.py [--farms ...] [--case hard] [--seeds 0 1 2 3 4] [--recall 0.95]

Per farm and perturbation seed, on the same maps as scripts/compare_line_methods.py, four oracle
groupings that know the truth (scored as that script scores, detections as their source plant):

* ``3sig``: its "bound" column (``oracle``): every true detection on its line, and every clutter plant
  within 3 x the noise of a true plant (dropped ones too) joined to that plant's line.  Recall ~1.
* ``band``: the true lines' geometry known (the polyline through each line's true plants, bend
  included): every detection within ``w`` of its nearest true line joins it, ``w`` the narrowest band
  (steps of 2 cm) whose lines recall reaches ``--recall`` -- what any grouping by distance to the
  lines alone (Eq. 1's data term) can get at that recall.
* ``disc``: every planting site known (dropped plants' too): every detection within ``r`` of a site
  joins that site's line, ``r`` the smallest reaching ``--recall``.
* ``site1``: the same with at most one detection per site (the nearest pairs first): a grouping that
  knows where every plant stands and that a site holds one plant.  A method knows neither (the
  in-row spacing is random, 0.74-1.22 m on the blueberry farm), so this is far above reach.

Prints the mean lines P/R of each over the seeds.  The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from compare_line_methods import FARMS, farm_truth, oracle  # noqa: E402

from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics  # noqa: E402
from osiris_ros.reasoning.geometry import polyline_distances  # noqa: E402
from osiris_ros.reasoning.testbeds import CASES, perturbed_case, scored_positions  # noqa: E402


def lines_pr(gt, pp, lines: dict) -> tuple[float, float]:
    """Lines precision / recall of the grouping ``lines`` ({true line id: detection ids})."""
    est = EstimatedStructure(pp.ids, scored_positions(gt, pp, "source"), None, lines, dict(gt.rows),
                             gt.sections)
    m = structure_metrics(est, gt)["lines"]
    return m["precision"], m["recall"]


def first_reaching(gt, pp, grouping, widths, recall: float) -> tuple[float, float, float]:
    """(P, R, width) of the narrowest ``grouping(width)`` whose recall reaches ``recall``."""
    pr = (0.0, 0.0)
    for w in widths:
        pr = lines_pr(gt, pp, grouping(w))
        if pr[1] >= recall:
            return pr[0], pr[1], float(w)
    return pr[0], pr[1], float(widths[-1])


def bounds(doc: dict, case: str, seed: int, recall: float) -> dict:
    gt, pp = perturbed_case(doc, case, seed)
    lids = sorted(gt.lines)
    pos_of = {int(p): gt.positions[i, :2] for i, p in enumerate(gt.plant_ids)}
    xy = pp.positions[:, :2]
    dist = np.full((len(xy), len(lids)), np.inf)
    for k, lid in enumerate(lids):
        v = np.array([pos_of[p] for p in gt.lines[lid]])
        c = v - v.mean(axis=0)
        axis = np.linalg.eigh(c.T @ c)[1][:, 1]
        dist[:, k] = polyline_distances(xy, v[np.argsort(v @ axis)]) if len(v) > 1 else \
            np.linalg.norm(xy - v[0], axis=1)
    near = np.argmin(dist, axis=1)
    d_near = dist[np.arange(len(xy)), near]

    def band(w):
        return {lids[k]: {int(pp.ids[i]) for i in np.flatnonzero((near == k) & (d_near <= w))}
                for k in range(len(lids))}

    line_of = {p: lid for lid, ps in gt.lines.items() for p in ps}
    site_line = [line_of[int(p)] for p in gt.plant_ids]
    d_site, j_site = cKDTree(gt.positions[:, :2]).query(xy, k=6)

    def disc(r):
        out = {lid: set() for lid in lids}
        for i in np.flatnonzero(d_site[:, 0] <= r):
            out[site_line[j_site[i, 0]]].add(int(pp.ids[i]))
        return out

    pairs = sorted(zip(d_site.ravel(), np.repeat(np.arange(len(xy)), 6), j_site.ravel(), strict=True))

    def one_per_site(r):
        out = {lid: set() for lid in lids}
        used_d, used_s = set(), set()
        for d, i, j in pairs:
            if d > r:
                break
            if i not in used_d and j not in used_s:
                used_d.add(i)
                used_s.add(j)
                out[site_line[j]].add(int(pp.ids[i]))
        return out

    widths = np.arange(0.10, 1.6, 0.02)
    out = {"3sig": tuple(oracle(doc, case, seed).values())}
    for name, grouping in (("band", band), ("disc", disc), ("site1", one_per_site)):
        out[name] = first_reaching(gt, pp, grouping, widths, recall)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--farms", nargs="+", default=list(FARMS), choices=FARMS)
    ap.add_argument("--case", default="hard", choices=list(CASES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--recall", type=float, default=0.95)
    a = ap.parse_args(argv)
    rows = []
    for farm in a.farms:
        fixed = farm in ("demo", "vineyard", "long", "riseholme")
        runs = [bounds(farm_truth(farm, 0 if fixed else s), a.case, s, a.recall) for s in a.seeds]
        row = {"farm": farm}
        for k in runs[0]:
            row[k] = [float(np.mean([r[k][m] for r in runs])) for m in range(len(runs[0][k]))]
        rows.append(row)
        print(f"{farm:15s} " + " | ".join(
            f"{k} {row[k][0]:.3f}/{row[k][1]:.3f}" + (f" at {row[k][2]:.2f} m" if len(row[k]) > 2 else "")
            for k in ("3sig", "band", "disc", "site1")), flush=True)
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
