"""The launcher's per-stage report (osiris_ros/run_report.py): keyframes in/out, and a keyframe a stage
did not pass on told apart as *failed* (the stage logged an error on it) or *lost* (no error)."""

from __future__ import annotations

from osiris_ros.run_report import ODOMETRY, format_table, stage_reports, starved

S = 1_000_000_000  # stamps 1 s apart


def _times(n_keyframes: int, graph_missing: set[int]) -> dict[str, dict[int, float]]:
    """Arrival times of a clean run of ``n_keyframes``, the graph missing for ``graph_missing``."""
    kf = [k * S for k in range(n_keyframes)]
    t: dict[str, dict[int, float]] = {"frames": {s: s / S for s in kf},
                                      ODOMETRY: {s: s / S + 0.01 for s in kf}}
    chain = ["/osiris/keyframe/pose", "/osiris/keyframe/depth", "/osiris/keyframe/semantics",
             "/osiris/mesh/updated_vertices", "/osiris/objects", "/osiris/places", "/osiris/scene_graph"]
    for i, topic in enumerate(chain):
        t[topic] = {s: s / S + 0.02 * (i + 1) for s in kf
                    if not (topic == "/osiris/scene_graph" and s // S in graph_missing)}
    return t


def test_a_keyframe_a_stage_failed_on_is_not_reported_lost():
    reports = stage_reports(_times(10, {2, 5, 7}), frames_total=10, errors={"scene_graph_node": 3})
    graph = {r.stage: r for r in reports}["scene_graph_node"]
    assert (graph.n_in, graph.n_out, graph.lost, graph.failed) == (10, 7, 3, 3)
    verdict = starved(reports)
    assert verdict.startswith("scene_graph_node failed on 3 of 10 keyframes") and "lost" not in verdict
    row = next(line for line in format_table(reports).splitlines() if line.startswith("scene_graph_node"))
    assert row.split()[1:5] == ["10", "7", "3", "0"]  # in, out, failed, lost


def test_keyframes_missing_without_an_error_are_lost():
    reports = stage_reports(_times(10, {4, 6}), frames_total=10, errors={"scene_graph_node": 1})
    graph = {r.stage: r for r in reports}["scene_graph_node"]
    assert (graph.lost, graph.failed) == (2, 1)
    assert starved(reports) == (
        "scene_graph_node failed on 1 of 10 keyframes (errors: logs/scene_graph_node.log); "
        "lost 1 of 10 (keyframes not passed on, no error)")
    clean = stage_reports(_times(10, set()), frames_total=10)
    assert all(r.lost == 0 for r in clean) and starved(clean).startswith("no stage lost a keyframe")
