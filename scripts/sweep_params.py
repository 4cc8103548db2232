#!/usr/bin/env python3
"""Parameter sweeps of the paper's Fig. 3-5 (IV-B) on a simulated farm, as PNG plots.

    scripts/sweep_params.py [--profile config/farms/demo.yaml] [--out DIR] [--runs 3]

Plant-labelled points: the produce faces of the generated farm model (no rendering), their vertices
voxel-downsampled (``--voxel``, a TSDF mesh's vertex spacing) with ``--vertex-noise`` of Gaussian
jitter per run.  For every cluster tolerance they are clustered into plant objects by plain
Euclidean clustering as in the paper (the clustering stage of osiris_ros/objects/clustering.py
with its canopy re-splitting off) and the scene is reasoned for every beta (CORAL's label cost,
in units of the measured line tolerance as ``SceneConfig.coral_beta``):

  fig3_objects_vs_cluster_tolerance.png   % found / % correct (radius 0.5 m)          (Fig. 3)
  fig4_lines_vs_cluster_tolerance.png     planting lines precision / recall, per beta  (Fig. 4)
  fig5_rows_vs_cluster_tolerance.png      rows precision / recall, per beta            (Fig. 5)

plus, on the ground-truth plants with 10 % dropped and 5 % clutter (no clustering):
  beta_sweep.png (lines / rows P, R against beta at 0.1 m noise) and noise_sweep.png (against the
  plant position noise at the default beta).  Every figure is the mean over ``--runs`` runs; the
  numbers are written to sweeps.json and the last line printed is that JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.eval.ground_truth import from_dict, perturb_plants  # noqa: E402
from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics  # noqa: E402
from osiris_ros.objects.clustering import ClusteringConfig, ObjectSegmenter  # noqa: E402
from osiris_ros.reasoning.scene import SceneConfig, reason  # noqa: E402
from osiris_ros.semantics import PRODUCE_IDS  # noqa: E402

TOLERANCES = [0.1, 0.14, 0.18, 0.22, 0.3, 0.4, 0.5]
BETAS = [1.0, 2.0, 6.0, 12.0]
"""CORAL label costs of Fig. 4-5 besides the default, in units of the measured line tolerance
(SceneConfig.coral_beta: about the number of plants a line must explain to pay for itself)."""
NOISES = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25]


def produce_vertices(farm, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-downsampled vertices of the farm's produce faces and their semantic labels."""
    faces = np.isin(farm.face_class, list(PRODUCE_IDS))
    tri = farm.faces[faces]
    pts = farm.vertices[tri.reshape(-1)].astype(np.float64)
    lab = np.repeat(farm.face_class[faces], 3)
    key = np.floor(pts / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return pts[first], lab[first]


def scores(st, positions, gt, labels=None) -> dict:
    m = structure_metrics(EstimatedStructure.from_scene(st, positions, labels=labels), gt, radius=0.5)
    return {"found": m["objects"]["found"], "correct": m["objects"]["correct"],
            "lines_p": m["lines"]["precision"], "lines_r": m["lines"]["recall"],
            "rows_p": m["rows"]["precision"], "rows_r": m["rows"]["recall"],
            "sections_exact": float(m["sections"]["exact"]), "n_objects": m["objects"]["n_est"]}


def mean_runs(rows: list[dict]) -> dict:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def plot_pr(ax, x, curves: dict, key: str, title: str, xlabel: str) -> None:
    for label, series in curves.items():
        line, = ax.plot(x, [s[f"{key}_p"] for s in series], "o-", label=f"precision {label}")
        ax.plot(x, [s[f"{key}_r"] for s in series], "s--", color=line.get_color(), label=f"recall {label}")
    ax.set(title=title, xlabel=xlabel, ylabel="precision / recall", ylim=(0, 1.05))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", type=Path, default=Path("config/farms/demo.yaml"))
    ap.add_argument("--out", type=Path, default=Path("/tmp/osiris_sweeps"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--voxel", type=float, default=0.08, help="vertex spacing of the plant surfaces (m)")
    ap.add_argument("--vertex-noise", type=float, default=0.02, help="vertex position noise (m)")
    a = ap.parse_args(argv)
    from osiris_ros.sim.farm import generate_farm
    from osiris_ros.sim.profile import load_profile

    farm, _ = generate_farm(load_profile(a.profile))
    gt = from_dict(farm.ground_truth)
    base_pts, base_lab = produce_vertices(farm, a.voxel)
    cfg = SceneConfig()
    betas = sorted({*BETAS, cfg.coral_beta})
    a.out.mkdir(parents=True, exist_ok=True)

    # Fig. 3-5: cluster tolerance x beta, plants from clustering.
    by_tol: dict[float, dict[float, list[dict]]] = {t: {b: [] for b in betas} for t in TOLERANCES}
    for run in range(a.runs):
        rng = np.random.default_rng(run)
        pts = base_pts + rng.normal(0.0, a.vertex_noise, base_pts.shape)
        for tol in TOLERANCES:
            # plain Euclidean clustering, as in the paper (no canopy re-splitting of touching plants)
            seg = ObjectSegmenter(ClusteringConfig(cluster_tolerance=tol, ground_search_radius=0.0,
                                                   plant_separation=0.0))
            up = seg.process(pts, base_lab, np.arange(len(pts)), 0)
            pos = np.array([o.position for o in up.updated]).reshape(-1, 3)
            for beta in betas:
                st = reason(pos, None, None, replace(cfg, coral_beta=beta))
                by_tol[tol][beta].append(scores(st, pos, gt))
        print(f"run {run}: clustering sweep done", flush=True)
    fig3 = {t: mean_runs(by_tol[t][cfg.coral_beta]) for t in TOLERANCES}
    curves = {f"beta={b:g}": [mean_runs(by_tol[t][b]) for t in TOLERANCES] for b in betas}

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(TOLERANCES, [fig3[t]["found"] for t in TOLERANCES], "o-", label="% found")
    ax.plot(TOLERANCES, [fig3[t]["correct"] for t in TOLERANCES], "s--", label="% correct")
    ax.set(title=f"Fig. 3: plant objects ({a.profile.stem} farm, {a.runs} runs)",
           xlabel="cluster tolerance (m)", ylabel="%", ylim=(0, 105))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(a.out / "fig3_objects_vs_cluster_tolerance.png", dpi=120)
    for key, name, title in (("lines", "fig4_lines_vs_cluster_tolerance.png", "Fig. 4: planting lines"),
                             ("rows", "fig5_rows_vs_cluster_tolerance.png", "Fig. 5: rows")):
        fig, ax = plt.subplots(figsize=(7, 4.5))
        plot_pr(ax, TOLERANCES, curves, key, f"{title} ({a.runs} runs)", "cluster tolerance (m)")
        fig.tight_layout()
        fig.savefig(a.out / name, dpi=120)
    plt.close("all")

    # beta and noise sweeps on perturbed ground-truth plants.
    beta_grid = sorted({0.5, 1.0, 2.0, 5.0, 8.0, 12.0, 20.0, cfg.coral_beta})  # line tolerances, as BETAS
    beta_rows, noise_rows = [], []
    for beta in beta_grid:
        runs = [perturb_plants(gt, np.random.default_rng(r)) for r in range(a.runs)]
        beta_rows.append(mean_runs([scores(reason(pp.positions, pp.ids, None, replace(cfg, coral_beta=beta)),
                                           pp.positions, gt) for pp in runs]))
    for noise in NOISES:
        noise_rows.append(mean_runs([scores(reason(pp.positions, pp.ids, None, cfg), pp.positions, gt)
                                     for pp in (perturb_plants(gt, np.random.default_rng(r), noise=noise)
                                                for r in range(a.runs))]))
    for name, x, rows_, xlabel, logx in (("beta_sweep.png", beta_grid, beta_rows, "beta (line tolerances)",
                                          True),
                                         ("noise_sweep.png", NOISES, noise_rows, "plant position noise (m)",
                                          False)):
        fig, ax = plt.subplots(figsize=(6, 4))
        plot_pr(ax, x, {"lines": rows_}, "lines", f"{name[:-4].replace('_', ' ')} ({a.runs} runs)", xlabel)
        plot_pr(ax, x, {"rows": rows_}, "rows", f"{name[:-4].replace('_', ' ')} ({a.runs} runs)", xlabel)
        if logx:
            ax.set_xscale("log")
        fig.tight_layout()
        fig.savefig(a.out / name, dpi=120)
    plt.close("all")
    result = {"profile": str(a.profile), "runs": a.runs, "default_beta": cfg.coral_beta,
              "cluster_tolerance": {str(t): {f"beta={b:g}": mean_runs(by_tol[t][b]) for b in betas}
                                    for t in TOLERANCES},
              "beta": {str(b): r for b, r in zip(beta_grid, beta_rows, strict=True)},
              "noise": {str(n): r for n, r in zip(NOISES, noise_rows, strict=True)}}
    (a.out / "sweeps.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}/fig3..5 + beta_sweep.png + noise_sweep.png + sweeps.json")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
