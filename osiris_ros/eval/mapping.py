"""Offline evaluation of the mapping stage (layers 1-2) on a simulated farm run.

:func:`keyframes` replays a run (``scripts/make_farm_bag.py`` output: ``bag/``, ``farm/``,
``ground_truth.json``) as the keyframes mapping_node would receive: ground-truth poses of the left
optical frame, selected as keyframe_node does (every ``distance`` metres or ``rotation_deg``), with
the simulator's exact depth or SGBM stereo depth of the bag's images, and the simulator's semantics.
:func:`mesh_accuracy` scores a labelled mesh against the farm model: distance of the vertices to the
true surfaces (open3d ray-casting scene), their labels against the true class of the nearest face,
and how much of the plants the keyframes saw is covered by produce-labelled vertices.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
from osiris_ros.perception.ground_truth import backproject, voxel_downsample
from osiris_ros.perception.sim_truth import SimulatorTruth
from osiris_ros.perception.stereo_depth import StereoDepth
from osiris_ros.playback.bag_source import BagSource
from osiris_ros.semantics import CLASS_BY_NAME, PRODUCE_IDS
from osiris_ros.sim.renderer import ground_lookup

DEPTH_SOURCES = ("ground_truth", "sgbm")


@dataclass(frozen=True)
class EvalKeyframe:
    stamp_ns: int
    T_odom_cam: np.ndarray  # noqa: N815
    depth: np.ndarray  # the depth mapping gets (exact or SGBM)
    labels: np.ndarray  # the simulator's semantics
    true_depth: np.ndarray  # exact depth (for what was visible)


def select_keyframes(stamps: np.ndarray, poses: list[np.ndarray], T_base_cam: np.ndarray,  # noqa: N803
                     distance: float, rotation_deg: float) -> list[tuple[int, np.ndarray]]:
    """(stamp, T_odom_cam) of the base_link poses keyframe_node's thresholds would select: the first
    pose, then each one ``distance`` metres or ``rotation_deg`` degrees from the last selected."""
    out: list[tuple[int, np.ndarray]] = []
    last = None
    for stamp, T in zip(np.asarray(stamps).tolist(), poses, strict=True):  # noqa: N806
        if last is not None:
            moved = np.linalg.norm(T[:3, 3] - last[:3, 3])
            cos = np.clip((np.trace(last[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)
            if moved < distance and np.degrees(np.arccos(cos)) < rotation_deg:
                continue
        last = T
        out.append((int(stamp), T @ T_base_cam))
    return out


def keyframes(run: Path, truth: SimulatorTruth, depth: str = "ground_truth", distance: float = 0.4,
              rotation_deg: float = 12.0, limit: int | None = None) -> Iterator[EvalKeyframe]:
    """The keyframes of a farm run (``truth``: its farm, ``SimulatorTruth(run / "farm")``) with
    ``depth`` from ``ground_truth`` or ``sgbm``."""
    if depth not in DEPTH_SOURCES:
        raise ValueError(f"depth={depth!r}: expected one of {DEPTH_SOURCES}")
    farm = truth.farm
    with BagSource(run / "bag") as bag:
        stamps, poses = ground_truth(bag, BagTopics().ground_truth)
        selected = select_keyframes(stamps, poses, farm.T_base_camera, distance, rotation_deg)[:limit]
        wanted = dict(selected)
        stereo = None
        if depth == "sgbm":
            camera = read_camera(bag, BagTopics())
            stereo = StereoDepth(camera.fx, camera.baseline, doffs=camera.doffs)
            frames = (f for f in stereo_frames(bag, BagTopics()) if f.stamp_ns in wanted)
        else:
            frames = iter(())
        for stamp, T in selected:  # noqa: N806
            true_depth, labels = truth.render(T, farm.camera)
            d = true_depth
            if stereo is not None:
                frame = next(frames, None)
                if frame is None or frame.stamp_ns != stamp:
                    raise ValueError(f"{run / 'bag'}: no stereo pair at keyframe stamp {stamp}")
                d = stereo.depth(frame.left, frame.right)
            yield EvalKeyframe(stamp, T, d, labels, true_depth)


def true_classes(farm, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance [m] to the nearest farm surface, class of that surface) of points (N,3)."""
    scene = farm.scene
    q = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
    closest = scene.compute_closest_points(q)
    near = closest["points"].numpy().astype(np.float64)
    prim = closest["primitive_ids"].numpy().astype(np.int64)
    dist = np.linalg.norm(near - points, axis=1)
    cls = farm.face_class[prim].astype(np.int64)
    ground = farm.face_material[prim] == 255
    if ground.any():
        g = near[ground]
        cls[ground] = ground_lookup(farm, g[:, 0], g[:, 1], g[:, 2], np.zeros(len(g), np.float32))[0]
    return dist, cls


class VisiblePlants:
    """The produce surface the keyframes saw (exact depth), one point per ``voxel`` voxel, with the
    number of keyframes that saw it (a surface seen once is not expected in a fused map)."""

    def __init__(self, voxel: float, max_depth: float, stride: int = 2, min_views: int = 2) -> None:
        self.voxel, self.max_depth, self.stride, self.min_views = voxel, max_depth, stride, min_views
        self._keys: list[np.ndarray] = []
        self._points: list[np.ndarray] = []

    def add(self, kf: EvalKeyframe, camera) -> None:
        pts, lab = backproject(kf.true_depth, kf.labels, camera, kf.T_odom_cam, self.stride, self.max_depth)
        pts = pts[np.isin(lab, list(PRODUCE_IDS))]
        centres, _, keys = voxel_downsample(pts, np.zeros(len(pts), np.int64), self.voxel)
        self._keys.append(keys)
        self._points.append(centres)

    def points(self) -> np.ndarray:
        """Voxel centres of the produce surface seen by at least ``min_views`` keyframes."""
        if not self._keys:
            return np.zeros((0, 3))
        keys = np.concatenate(self._keys)
        pts = np.concatenate(self._points)
        uniq, first, counts = np.unique(keys, return_index=True, return_counts=True)
        return pts[first[counts >= self.min_views]]


def mesh_accuracy(farm, truth_doc: dict, vertices: np.ndarray, labels: np.ndarray, visible: np.ndarray,
                  voxel: float, min_visible_points: int = 20, plant_coverage: float = 0.5) -> dict:
    """Accuracy of a labelled mesh (see the module docstring). ``visible`` (M,3): produce surface
    points the keyframes saw; a plant counts as visible with at least ``min_visible_points`` of them
    and as covered when ``plant_coverage`` of them have a produce vertex within 1.5 voxels."""
    from scipy.spatial import cKDTree

    produce = list(PRODUCE_IDS)
    dist, cls = true_classes(farm, vertices)
    is_produce = np.isin(labels, produce)
    true_produce = np.isin(cls, produce)
    out = {
        "vertices": int(len(vertices)),
        "distance_m": {"median": _r(np.median(dist)), "p90": _r(np.percentile(dist, 90)),
                       "p99": _r(np.percentile(dist, 99))},
        "distance_voxels_median": _r(np.median(dist) / voxel),
        "within_1.5_voxels": _r(np.mean(dist <= 1.5 * voxel)),
        "label_accuracy": _r(np.mean(labels == cls)),
        "produce_vertices": int(is_produce.sum()),
        # of the produce-labelled vertices, those on a true produce surface (the SGBM failure:
        # plant labels thrown onto the ground behind the canopy)
        "produce_precision": _r(np.mean(true_produce[is_produce])) if is_produce.any() else None,
        "produce_recall": _r(np.mean(is_produce[true_produce])) if true_produce.any() else None,
        "soil_or_path_as_produce": int(np.sum(is_produce & np.isin(cls, [CLASS_BY_NAME[n].id for n in
                                                                          ("soil", "path", "grass")]))),
    }
    if len(visible):
        tree = cKDTree(vertices[is_produce]) if is_produce.any() else None
        d = tree.query(visible, k=1)[0] if tree is not None else np.full(len(visible), np.inf)
        seen = d <= 1.5 * voxel
        out["visible_produce_surface_covered"] = _r(np.mean(seen))
        # of the visible produce surface not covered: has it a mesh vertex of another class, or none?
        if not seen.all():
            d_any = cKDTree(vertices).query(visible[~seen], k=1)[0]
            out["uncovered_with_other_label"] = _r(np.mean(d_any <= 1.5 * voxel))
        plants = truth_doc["plants"]
        n_visible = n_covered = 0
        for p in plants:
            lo, hi = np.asarray(p["bbox_min"]) - voxel, np.asarray(p["bbox_max"]) + voxel
            inside = np.all((visible >= lo) & (visible <= hi), axis=1)
            if inside.sum() < min_visible_points:
                continue
            n_visible += 1
            n_covered += bool(np.mean(seen[inside]) >= plant_coverage)
        out["visible_plants"] = n_visible
        out["visible_plants_covered"] = _r(n_covered / n_visible) if n_visible else None
    return out


def _r(x: float) -> float:
    return round(float(x), 4)
