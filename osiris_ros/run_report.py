"""What each stage of a pipeline run did: keyframes in and out, losses, latency per keyframe.

ROS-free: it reads the arrival times the launcher's monitor noted (stamp -> first arrival, per topic;
:class:`osiris_ros.pipeline_monitor.Arrivals`) and the pipeline description
(:data:`osiris_ros.pipeline.STAGE_INPUTS` / ``STAGE_OUTPUTS``). A stage's input keyframes are the
stamps that arrived on all its input topics; its output, the stamps on its output topic; its latency
for one keyframe, the arrival of the output minus the latest arrival of its inputs (all measured in
the monitor's process, so DDS delivery is included). A keyframe a stage did not pass on was either
*failed* (the stage hit an error on it, logged it and went on: its node counts these at shutdown,
``errors``) or *lost* (no error: dropped by a queue or a join on the way).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from osiris_ros.pipeline import STAGE_INPUTS, STAGE_OUTPUTS

ODOMETRY = "/osiris/odometry"


@dataclass
class StageReport:
    """One stage of a run: keyframes in / out, not passed on (``lost``, of which ``failed`` on an
    error the node logged), latency median and 95th percentile (ms), inputs skipped on an error."""

    stage: str
    n_in: int
    n_out: int
    lost: int
    latency_median_ms: float | None
    latency_p95_ms: float | None
    errors: int = 0

    @property
    def failed(self) -> int:
        """Keyframes not passed on that the stage's own errors account for."""
        return min(self.errors, self.lost)

    def as_dict(self) -> dict:
        return {**asdict(self), "failed": self.failed}


def stage_reports(times: Mapping[str, Mapping[int, float]],
                  inputs: Mapping[str, tuple[str, ...]] = STAGE_INPUTS,
                  outputs: Mapping[str, str] = STAGE_OUTPUTS, frames_total: int | None = None,
                  errors: Mapping[str, int] | None = None) -> list[StageReport]:
    """Per-stage figures from first-arrival times (``times[topic][stamp_ns] = seconds``).

    keyframe_node's input is every camera frame (``frames_total``, the bag's, if given) and its output
    every keyframe; it loses a frame that gets no odometry; its latency is that of the odometry of each
    frame (the camera frame to ``/osiris/odometry``). ``errors``: inputs each stage skipped on an error.
    """
    errors = errors or {}
    reports = []
    for stage, topics in inputs.items():
        out_topic = outputs[stage]
        arrived = [times.get(t, {}) for t in topics]
        stamps_in = set.intersection(*(set(a) for a in arrived)) if arrived else set()
        out = times.get(out_topic, {})
        if stage == "keyframe_node":
            odometry = times.get(ODOMETRY, {})
            n_out = len(out)
            latency = [odometry[s] - arrived[0][s] for s in stamps_in if s in odometry]
            if frames_total is not None:  # the monitor may miss a frame the node got (best effort)
                stamps_in = range(frames_total)
                lost = max(frames_total - len(odometry), 0)
            else:
                lost = len(stamps_in - set(odometry))
        else:
            n_out = len(stamps_in & set(out))
            lost = len(stamps_in) - n_out
            latency = [out[s] - max(a[s] for a in arrived) for s in stamps_in if s in out]
        ms = np.array(latency) * 1e3
        reports.append(StageReport(
            stage, len(stamps_in), n_out, lost,
            round(float(np.median(ms)), 1) if len(ms) else None,
            round(float(np.percentile(ms, 95)), 1) if len(ms) else None,
            int(errors.get(stage, 0)),
        ))
    return reports


def starved(reports: list[StageReport]) -> str:
    """One sentence: where keyframes first failed (an error the stage logged) or were lost (no
    error: a queue or a join dropped them), or that all reached the graph."""
    for r in reports:
        if not r.lost:
            continue
        if r.stage == "keyframe_node":
            return f"{r.stage} lost {r.lost} of {r.n_in} (frames without odometry)"
        parts = []
        if r.failed:
            parts.append(f"failed on {r.failed} of {r.n_in} keyframes (errors: logs/{r.stage}.log)")
        if r.lost - r.failed:
            parts.append(f"lost {r.lost - r.failed} of {r.n_in} (keyframes not passed on, no error)")
        return f"{r.stage} " + "; ".join(parts)
    slow = max((r for r in reports if r.latency_median_ms is not None),
               key=lambda r: r.latency_median_ms, default=None)
    tail = f"; slowest stage {slow.stage} ({slow.latency_median_ms:.0f} ms median)" if slow else ""
    return f"no stage lost a keyframe{tail}"


def end_to_end_ms(times: Mapping[str, Mapping[int, float]], frames: str = "frames",
                  graph: str = "/osiris/scene_graph") -> tuple[float | None, float | None]:
    """Median and p95 (ms) from a keyframe's camera frame to the graph that holds it."""
    src, dst = times.get(frames, {}), times.get(graph, {})
    lat = np.array([dst[s] - src[s] for s in set(src) & set(dst)]) * 1e3
    if not len(lat):
        return None, None
    return round(float(np.median(lat)), 1), round(float(np.percentile(lat, 95)), 1)


def format_table(reports: list[StageReport]) -> str:
    """The per-stage table as fixed-width text."""
    head = (f"{'stage':<18} {'in':>5} {'out':>5} {'failed':>6} {'lost':>5} {'median ms':>10} {'p95 ms':>8}")
    rows = [head, "-" * len(head)]
    for r in reports:
        med = "-" if r.latency_median_ms is None else f"{r.latency_median_ms:.0f}"
        p95 = "-" if r.latency_p95_ms is None else f"{r.latency_p95_ms:.0f}"
        rows.append(f"{r.stage:<18} {r.n_in:>5} {r.n_out:>5} {r.failed:>6} {r.lost - r.failed:>5} "
                    f"{med:>10} {p95:>8}")
    return "\n".join(rows)
