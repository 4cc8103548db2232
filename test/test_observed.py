"""Restricting a ground truth to what a drive observed."""

from __future__ import annotations

import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.eval.ground_truth import from_dict
from osiris_ros.eval.metrics import EstimatedStructure, structure_metrics
from osiris_ros.eval.observed import FinalVertices, headline_metrics, observed_truth


def _truth() -> dict:
    plants = [{"id": i, "position": [float(i), 0.0, 0.5], "bbox_min": [i - 0.3, -0.3, 0.0],
               "bbox_max": [i + 0.3, 0.3, 1.0], "crop": "berry", "line": i // 5, "section": 0}
              for i in range(10)]
    lines = [{"id": 0, "points": [[0, 0], [4, 0]], "crop": "berry", "section": 0, "plants": [0, 1, 2, 3, 4]},
             {"id": 1, "points": [[5, 0], [9, 0]], "crop": "berry", "section": 0, "plants": [5, 6, 7, 8, 9]}]
    rows = [{"id": 0, "lines": [0, 1], "centerline": [[0, 1], [9, 1]], "width": 3.0, "section": 0}]
    sections = [{"id": 0, "crop": "berry", "rows": [0], "lines": [0, 1], "polygon": []}]
    return {"schema": "osiris_ground_truth/1", "plants": plants, "lines": lines, "rows": rows,
            "sections": sections}


def test_only_well_seen_plants_lines_and_their_rows_remain() -> None:
    # 50 produce vertices in plants 0..5, 3 in plant 6: plant 6 was glimpsed, not observed.
    pts = [np.tile([i, 0.0, 0.5], (50, 1)) for i in range(6)] + [np.tile([6, 0.0, 0.5], (3, 1))]
    observed = observed_truth(_truth(), np.concatenate(pts), min_vertices=40, min_line_plants=4)
    assert [p["id"] for p in observed["plants"]] == [0, 1, 2, 3, 4, 5]
    assert [(ln["id"], ln["plants"]) for ln in observed["lines"]] == [(0, [0, 1, 2, 3, 4])]
    assert observed["rows"] == []  # line 1 has a single observed plant
    assert [(s["rows"], s["lines"]) for s in observed["sections"]] == [([], [0])]


def test_nothing_seen_leaves_an_empty_truth() -> None:
    observed = observed_truth(_truth(), np.zeros((0, 3)), min_vertices=40, min_line_plants=4)
    assert observed["plants"] == observed["lines"] == observed["rows"] == observed["sections"] == []


def test_a_plant_of_an_unobserved_line_is_on_no_line() -> None:
    # plants 0..4 observed (line 0) and plant 5 alone of line 1: line 1 is not observed, so plant 5
    # must not stand for a one-plant line that lowers line recall
    pts = [np.tile([i, 0.0, 0.5], (50, 1)) for i in range(6)]
    observed = observed_truth(_truth(), np.concatenate(pts), min_vertices=40, min_line_plants=4)
    lines = metrics_lines(observed)
    assert lines == {0: {0, 1, 2, 3, 4}}
    assert [p["line"] for p in observed["plants"]] == [0, 0, 0, 0, 0, None]


def test_headline_counts_a_real_plant_outside_the_observed_part_as_correct() -> None:
    # plants 0..4 observed; the graph has them on one line, plus plant 6 (real, glimpsed) and a
    # phantom at y = 5: correct counts 6 of 7 (the paper's: estimates that are real plants), found
    # counts 5 of the 5 observed; the line's precision is against the farm's line, its recall the
    # observed line's
    truth = _truth()
    observed = observed_truth(truth, np.concatenate([np.tile([i, 0.0, 0.5], (50, 1)) for i in range(5)]),
                              min_vertices=40, min_line_plants=4)
    pos = np.array([[x, y, 0.5] for x, y in ((0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (6, 0), (3, 5))])
    est = EstimatedStructure(np.arange(7), pos, None, {0: {0, 1, 2, 3, 4}}, {}, {})
    seen = structure_metrics(est, from_dict(observed))
    m = headline_metrics(seen, structure_metrics(est, from_dict(truth)))
    assert m["objects"]["found"] == 100.0
    assert m["objects"]["correct"] == m["objects"]["distinct"] == pytest.approx(100 * 6 / 7)
    assert (m["lines"]["precision"], m["lines"]["recall"]) == (1.0, 1.0)
    assert seen["objects"]["correct"] == pytest.approx(100 * 5 / 7)


def metrics_lines(doc: dict) -> dict:
    from osiris_ros.eval.ground_truth import from_dict

    return {k: v for k, v in from_dict(doc).lines.items() if v}


def test_final_vertices_count_each_vertex_once_in_its_last_state() -> None:
    final = FinalVertices()
    final.add([1, 2, 3], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], [3, 3, 1])
    final.add([1, 2], [[0, 0, 0.01], [1, 0, 0]], [3, 0])  # 1 seen again (moved), 2 left the surface
    final.add([3], [[2, 0, 0]], [4])  # 3 relabelled fruit
    np.testing.assert_allclose(final.points([3, 4]), [[0, 0, 0.01], [2, 0, 0]])
    assert final.points([5]).shape == (0, 3)


def test_observed_rule_is_the_clustering_minimum_at_any_voxel_size() -> None:
    # the same 0.3 m x 0.3 m patch of one plant, meshed at 5 and at 10 cm: observed at both sizes with
    # a 0.05 m² minimum, at neither with 0.2 m²
    from osiris_ros.objects.clustering import ClusteringConfig

    for voxel in (0.05, 0.1):
        g = np.arange(-0.15, 0.15, voxel / 1.5 ** 0.5)  # 1.5 vertices per voxel face
        x, z = np.meshgrid(g, g)
        patch = np.stack([x.ravel(), np.zeros(x.size), 0.5 + z.ravel()], axis=1)
        for area, seen in ((0.05, [0]), (0.2, [])):
            cfg = ClusteringConfig(vertex_spacing=voxel, min_plant_area=area)
            observed = observed_truth(_truth(), patch, cfg.min_vertices, min_line_plants=4)
            assert [p["id"] for p in observed["plants"]] == seen, (voxel, area)


def _run_demo():
    """``scripts/run_demo.py`` as a module."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("run_demo_script", root / "scripts" / "run_demo.py")
    run_demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_demo)
    return run_demo


def test_demo_scores_with_the_clustering_minimum_the_run_used(tmp_path) -> None:
    # scripts/run_demo.py reads the run's params files (main, then the run's overrides) for the rule
    from osiris_ros import paths
    from osiris_ros.objects.clustering import ClusteringConfig

    run_demo = _run_demo()
    override = tmp_path / "launch_params.yaml"
    override.write_text("/**/clustering_node:\n  ros__parameters:\n    min_plant_area: 0.3\n")
    main = paths.config_path("osiris.yaml")
    assert run_demo.node_config(ClusteringConfig, "clustering_node", [main]) == ClusteringConfig()
    cfg = run_demo.node_config(ClusteringConfig, "clustering_node", [main, override])
    assert cfg.min_plant_area == 0.3 and cfg.min_vertices == 45


def test_demo_observed_part_at_the_views_spacing_is_what_the_views_saw(small_farm, tmp_path) -> None:  # noqa: F811
    # --observed-at views: the frames at keyframe_node's views.* spacing (0.2 m, half the keyframes'),
    # which the mapping integrates too, see more of the produce from two frames; with views off
    # (views.min_translation_m 0) they are the keyframes
    from osiris_ros import paths

    run_demo = _run_demo()
    main = paths.config_path("osiris.yaml")
    at_keyframes = run_demo.seen_produce(small_farm.root, [main], "keyframes")
    at_views = run_demo.seen_produce(small_farm.root, [main], "views")
    assert len(at_keyframes) > 0 and len(at_views) > 1.2 * len(at_keyframes)
    off = tmp_path / "launch_params.yaml"
    off.write_text("/**/keyframe_node:\n  ros__parameters:\n    views:\n      min_translation_m: 0.0\n")
    np.testing.assert_array_equal(run_demo.seen_produce(small_farm.root, [main, off], "views"), at_keyframes)
