#!/usr/bin/env python3
"""Evaluate a scene graph against ground truth with the paper's metrics (IV-B).

    scripts/evaluate.py --graph scene_graph.json --truth ground_truth.json [--radius 0.5]

Prints objects % found / % correct, lines / rows / sections precision and recall (Eq. 2; see
osiris_ros/eval/metrics.py for how plants, lines and rows are matched), and the same figures as one
JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.eval.metrics import evaluate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--graph", type=Path, required=True, help="scene graph JSON (osiris_scene_graph/1)")
    ap.add_argument("--truth", type=Path, required=True, help="ground truth JSON (osiris_ground_truth/1)")
    ap.add_argument("--radius", type=float, default=0.5, help="object match radius (m), default 0.5")
    a = ap.parse_args(argv)
    docs = []
    for what, path in (("graph", a.graph), ("truth", a.truth)):
        try:
            docs.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            print(f"evaluate.py: cannot read --{what} {path}: {exc}", file=sys.stderr)
            return 2
    try:
        m = evaluate(docs[0], docs[1], a.radius)
    except ValueError as exc:
        print(f"evaluate.py: {exc}", file=sys.stderr)
        return 2
    o = m["objects"]
    print(f"objects  found {o['found']:6.2f} %  correct {o['correct']:6.2f} %  "
          f"(radius {o['radius']} m, {o['n_est']} estimated, {o['n_gt']} true)")
    for k in ("lines", "rows", "sections"):
        v = m[k]
        extra = f"  exact {v['exact']}" if k == "sections" else ""
        print(f"{k:8s} precision {v['precision']:.4f}  recall {v['recall']:.4f}  "
              f"({v['n_est']} estimated, {v['n_gt']} true){extra}")
    print(json.dumps(m))
    return 0


if __name__ == "__main__":
    sys.exit(main())
