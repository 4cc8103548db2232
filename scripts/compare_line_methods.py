#!/usr/bin/env python3
"""CORAL against sequential RANSAC and Hough on the same perturbed plant maps (issue 11), one table.

    scripts/compare_line_methods.py [--farms demo vineyard long riseholme blueberry vineyard_alley]
                                    [--cases clean noisy hard hard_bent] [--seeds 0 1 2]
                                    [--search-seeds 0 1 2] [--methods coral ransac hough]
                                    [--save RUN.json] [--against OLD.json]

Farms: the simulator's profiles ``config/farms/{demo,vineyard,long}.yaml`` (their layout's plants,
osiris_ros.reasoning.testbeds.profile_truth), the surveyed Riseholme vineyard
(test/data/lcas_riseholme_vineyard_gt, 120 vines), and two synthetic farms generated per seed: a
blueberry farm (2 blocks x 5 lines of 133-222 bushes 0.74-1.22 m apart, lines 3.0-3.3 m apart) and a
vineyard (467 vines, 7 lines 3.0 m apart, 5-7 m gaps inside the lines, a 13 m cross alley -> two
sections).  Cases (testbeds.CASES): clean; noisy (0.1 m, 10 % dropped, 5 % clutter); hard (0.25 m,
30 % dropped, 20 % clutter, the rows bent 1 m per 200 m of row); hard_bent (the same, every farm
bent 1 m whatever its rows' length).  Every figure is the mean of the paper's Eq. 2 over plant sets
(osiris_ros.eval.metrics) over the runs of a cell: every perturbation seed (``--seeds``: the map's noise,
drops and clutter, and the synthetic farms' draw) with every search seed (``--search-seeds``:
SceneConfig.seed, the random draws of the line search and of the scale estimate; RANSAC's samples).  One
run's lines recall on the hard case spreads by 0.04-0.24 (standard deviation) over search seeds, so a
cell averages both: the default 3 x 3 = 9 runs per cell; "+-" is the standard error of the mean lines
recall over them.  ``--save FILE`` writes every run's figures; ``--against FILE`` (a saved run of the
same command on other code) prints, per cell, the change of the mean lines P/R, rows R and sections and
the standard error of that change from the paired runs (same farm, case, seed and search seed): a
change of the mean larger than about twice its standard error is one the runs support.  By default
every detected plant stands for the plant it was made from (the perturbation knows it; clutter for
no plant), so the figures measure the grouping alone -- with ``--match radius`` a detection stands
for the nearest true plant within 0.5 m, as the pipeline is scored, and at 0.25 m noise ~11 % of the
detections are farther than that from every true plant, which caps precision near 0.89 even for a
perfect grouping.  "sect" is the
share of runs with the sections exact; "lines" the mean number of lines found / true; "bound" the
lines P/R of the true lines with the clutter inside their 3-sigma band (what any method that keeps
the plants within 3 sigma of their line gets: clutter there is indistinguishable).  The last line is
JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics  # noqa: E402
from osiris_ros.reasoning.scene import METHODS, SceneConfig, reason  # noqa: E402
from osiris_ros.reasoning.survey import read_survey  # noqa: E402
from osiris_ros.reasoning.testbeds import (  # noqa: E402
    CASES,
    blueberry_truth,
    perturbed_case,
    profile_truth,
    riseholme_truth,
    scored,
    scored_positions,
    vineyard_truth,
)

FARMS = ("demo", "vineyard", "long", "riseholme", "blueberry", "vineyard_alley")
RISEHOLME = (ROOT / "test" / "data" / "lcas_riseholme_vineyard_gt"
             / "riseholme_vineyard_easting_northing_vines.csv")


def farm_truth(name: str, seed: int) -> dict:
    """Ground-truth document of farm ``name`` (the synthetic farms are drawn with ``seed``)."""
    if name in ("demo", "vineyard", "long"):
        return profile_truth(ROOT / "config" / "farms" / f"{name}.yaml")
    if name == "riseholme":
        plants = read_survey(RISEHOLME)
        return riseholme_truth(plants.names, plants.positions)
    rng = np.random.default_rng(1000 + seed)
    return blueberry_truth(rng) if name == "blueberry" else vineyard_truth(rng)


def score(doc: dict, case: str, seed: int, method: str, cfg: SceneConfig, match: str = "source") -> dict:
    """Mean figures of one run.  ``match="source"``: every detected plant is scored as the plant it
    was made from (clutter as nothing), the grouping alone; ``"radius"``: as the pipeline is scored,
    the nearest true plant within 0.5 m (a plant displaced farther counts as clutter)."""
    gt, pp = perturbed_case(doc, case, seed)
    t0 = time.perf_counter()
    st = reason(pp.positions, pp.ids, None, cfg, method=method)
    dt = time.perf_counter() - t0
    m = scored(st, gt, pp, match)
    return {"lines_p": m["lines"]["precision"], "lines_r": m["lines"]["recall"],
            "rows_p": m["rows"]["precision"], "rows_r": m["rows"]["recall"],
            "sections": float(m["sections"]["exact"]), "n_lines": m["lines"]["n_est"],
            "n_gt": m["lines"]["n_gt"], "time_s": dt}


def oracle(doc: dict, case: str, seed: int, match: str = "source") -> dict:
    """The bound of any grouping that keeps a plant within 3 sigma of its line: the true lines, and
    every clutter plant within 3 x the case's noise (at least 0.1 m) of a true plant
    joined to that line (clutter there cannot be told from a plant): an optimistic bound."""
    gt, pp = perturbed_case(doc, case, seed)
    c = CASES[case]
    band = max(3.0 * c["noise"], 0.1)
    line_of = {p: lid for lid, ps in gt.lines.items() for p in ps}
    lines = {lid: set() for lid in gt.lines}
    true = pp.source >= 0
    for i in np.flatnonzero(true):
        lines[line_of[int(pp.source[i])]].add(int(pp.ids[i]))
    cl = np.flatnonzero(~true)
    if len(cl):
        from scipy.spatial import cKDTree

        d, j = cKDTree(gt.positions[:, :2]).query(pp.positions[cl, :2])
        for i, dd, jj in zip(cl, d, j, strict=True):
            if dd < band:
                lines[line_of[int(gt.plant_ids[jj])]].add(int(pp.ids[i]))
    est = EstimatedStructure(pp.ids, scored_positions(gt, pp, match), None, lines, dict(gt.rows), gt.sections)
    m = structure_metrics(est, gt)
    return {"lines_p": m["lines"]["precision"], "lines_r": m["lines"]["recall"]}


FIGURES = ("lines_p", "lines_r", "rows_p", "rows_r", "sections")


def _key(farm: str, case: str, method: str) -> str:
    return f"{farm}/{case}/{method}"


def cell_summary(runs: list[dict]) -> dict:
    """Mean of every figure over a cell's runs, and ``lines_r_se``: the standard error of the mean
    lines recall (0 for one run)."""
    out = {k: float(np.mean([r[k] for r in runs])) for k in runs[0] if k not in ("seed", "search_seed")}
    r = np.array([x["lines_r"] for x in runs])
    out["lines_r_se"] = float(r.std(ddof=1) / np.sqrt(len(r))) if len(r) > 1 else 0.0
    out["runs"] = len(runs)
    return out


def paired_change(runs: list[dict], old: list[dict]) -> dict | None:
    """Mean change of each figure from the ``old`` runs of the same cell to ``runs``, over the runs
    both have (same seed and search seed), with its standard error (of the paired differences);
    None without a common run."""
    by = {(o["seed"], o["search_seed"]): o for o in old}
    pairs = [(r, by[(r["seed"], r["search_seed"])]) for r in runs if (r["seed"], r["search_seed"]) in by]
    if not pairs:
        return None
    out = {"pairs": len(pairs)}
    for k in FIGURES:
        d = np.array([a[k] - b[k] for a, b in pairs])
        out[k] = float(d.mean())
        out[k + "_se"] = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--farms", nargs="+", default=list(FARMS), choices=FARMS)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                    help="perturbation seeds (the map's noise, drops, clutter; the synthetic farms)")
    ap.add_argument("--search-seeds", nargs="+", type=int, default=[0, 1, 2],
                    help="seeds of the line search (SceneConfig.seed), each run with each --seeds")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--match", choices=("source", "radius"), default="source",
                    help="score detections as their source plant (default) or by the 0.5 m radius")
    ap.add_argument("--save", type=Path, help="write every run's figures (JSON) for a later --against")
    ap.add_argument("--against", type=Path, help="a --save of the same command on other code: print the "
                    "paired change of each cell")
    a = ap.parse_args(argv)
    old = json.loads(a.against.read_text())["runs"] if a.against else {}
    out, saved = [], {}
    head = f"{'farm':15s} {'case':9s} " + " | ".join(
        f"{m:>6s} lines P/R (+-se)  rows P/R  sect  lines" for m in a.methods)
    print(head)
    t_start = time.perf_counter()
    for farm in a.farms:
        fixed = farm in ("demo", "vineyard", "long", "riseholme")
        docs = {s: farm_truth(farm, 0 if fixed else s) for s in a.seeds}
        for case in a.cases:
            cells, deltas, row = [], [], {"farm": farm, "case": case}
            for method in a.methods:
                runs = []
                for s in a.seeds:
                    for q in a.search_seeds:
                        r = score(docs[s], case, s, method, SceneConfig(seed=q), a.match)
                        runs.append({"seed": s, "search_seed": q, **r})
                saved[_key(farm, case, method)] = runs
                mean = cell_summary(runs)
                row[method] = mean
                cells.append(f"{method:>6s} {mean['lines_p']:.3f}/{mean['lines_r']:.3f} "
                             f"(+-{mean['lines_r_se']:.3f}) {mean['rows_p']:.3f}/{mean['rows_r']:.3f} "
                             f"{mean['sections']:4.2f} {mean['n_lines']:4.1f}/{mean['n_gt']:.0f}")
                ch = paired_change(runs, old.get(_key(farm, case, method), []))
                if ch is not None:
                    row[method]["change"] = ch
                    deltas.append(f"{method:>6s} lines P {ch['lines_p']:+.3f}+-{ch['lines_p_se']:.3f} "
                                  f"R {ch['lines_r']:+.3f}+-{ch['lines_r_se']:.3f} rows R "
                                  f"{ch['rows_r']:+.3f}+-{ch['rows_r_se']:.3f} sect {ch['sections']:+.2f} "
                                  f"({ch['pairs']} pairs)")
            bound = [oracle(docs[s], case, s, a.match) for s in a.seeds]
            row["bound"] = {k: float(np.mean([b[k] for b in bound])) for k in bound[0]}
            cells.append(f"bound {row['bound']['lines_p']:.3f}/{row['bound']['lines_r']:.3f}")
            out.append(row)
            print(f"{farm:15s} {case:9s} " + " | ".join(cells), flush=True)
            if deltas:
                print(f"{'':15s} {'change':9s} " + " | ".join(deltas), flush=True)
    print(f"{len(a.seeds)} x {len(a.search_seeds)} runs per cell, {time.perf_counter() - t_start:.0f} s",
          flush=True)
    if a.save:
        a.save.write_text(json.dumps({"argv": sys.argv[1:] if argv is None else argv, "runs": saved}))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
