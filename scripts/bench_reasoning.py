#!/usr/bin/env python3
"""Time one full scene-reasoning pass (CORAL lines + rows + sections) for 500 / 2,000 / 5,000 plants.

    scripts/bench_reasoning.py [--sizes 500 2000 5000] [--repeats 3] [--reference-max 2000]

Farm: straight planting lines 3 m apart, plants 0.7-1.2 m apart along them (the paper's berry farm
has ~5,000 bushes on 14 rows of 250 m), 0.1 m noise, 10 % of the plants dropped, 5 % clutter.
For each size: the cold pass (no previous solution), the warm pass (the next keyframe: previous
solution + 1 % new plants, positions re-estimated with 2 cm jitter; a block-coordinate step around
the new plants), wall and CPU time (process time: what the pass costs when the machine is shared;
BLAS runs single-threaded unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS say otherwise: on 2 shared
cores its worker threads spin and double the CPU time of the small products here), and, beside it,
the cvxpy exact reference (CLARABEL) on the same relaxation as the warm pass's CORAL solve.  The last line is
JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads its BLAS

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.reasoning import coral  # noqa: E402
from osiris_ros.reasoning.coral_reference import solve_reference  # noqa: E402
from osiris_ros.reasoning.scene import SceneConfig, reason  # noqa: E402


def straight_farm(n_plants: int, rng: np.random.Generator) -> np.ndarray:
    """About ``n_plants`` plants (before drop / clutter) on lines of ~250 m, 3 m apart."""
    per_line = min(n_plants // 2, 270)
    n_lines = max(2, int(round(n_plants / per_line)))
    pts = []
    for k in range(n_lines):
        x = np.cumsum(rng.uniform(0.7, 1.2, per_line))
        pts.append(np.column_stack([x, np.full(per_line, 3.0 * k)]))
    p = np.vstack(pts)
    c, s = np.cos(0.4), np.sin(0.4)
    p = p @ np.array([[c, s], [-s, c]])
    p = p[rng.random(len(p)) >= 0.1]
    p = p + rng.normal(0.0, 0.1, p.shape)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return np.vstack([p, rng.uniform(lo, hi, (int(0.05 * len(p)), 2))])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 5000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference-max", type=int, default=5000, help="largest size solved with cvxpy too")
    a = ap.parse_args(argv)
    cfg = SceneConfig()
    out = []
    for n in a.sizes:
        rng = np.random.default_rng(n)
        pts = straight_farm(n, rng)
        ids = np.arange(len(pts))
        t0, c0 = time.perf_counter(), time.process_time()
        first = reason(pts[: int(0.99 * len(pts))], ids[: int(0.99 * len(pts))], None, cfg)
        cold, cold_cpu = time.perf_counter() - t0, time.process_time() - c0
        warm_t, warm_cpu, stats = [], [], {}
        for _ in range(a.repeats):
            jitter = pts + rng.normal(0.0, 0.02, pts.shape)
            t0, c0 = time.perf_counter(), time.process_time()
            st = reason(jitter, ids, None, cfg, first.state)
            warm_t.append(time.perf_counter() - t0)
            warm_cpu.append(time.process_time() - c0)
            stats = st.stats
        # CPU time beside wall time: on a shared, loaded machine the wall time measures the load
        row = {"plants": len(pts), "cold_s": round(cold, 3), "warm_s": round(float(np.median(warm_t)), 3),
               "cold_cpu_s": round(cold_cpu, 3), "warm_cpu_s": round(float(np.median(warm_cpu)), 3),
               "lines": stats["lines"], "rows": stats["rows"], "sections": stats["sections"],
               "warm_rounds": stats["rounds"], "warm_coral_iterations": stats["coral_iterations"],
               "line_tolerance_m": round(st.state.lines.scale.tolerance, 3)}
        if len(pts) <= a.reference_max:
            # The relaxation of the warm pass: its lines as hypotheses (+ the outlier label).
            lines = np.array([ln.line for ln in st.lines])
            cc = cfg.line_config().scaled_coral(st.state.lines.scale.tolerance)  # the measured scale
            prob = coral.build_problem(pts, lines, cc)
            t0 = time.perf_counter()
            pd = coral.solve(prob, cc)
            t_pd = time.perf_counter() - t0
            t0 = time.perf_counter()
            ref = solve_reference(prob)
            row.update({"coral_solve_s": round(t_pd, 3), "cvxpy_solve_s": round(time.perf_counter() - t0, 3),
                        "coral_energy": round(pd.energy, 4), "cvxpy_energy": round(ref.energy, 4),
                        "relative_gap": round((pd.energy - ref.energy) / ref.energy, 6)})
        out.append(row)
        print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
