"""Stereo keyframes of a recorded bag, for depth training and evaluation (no ROS graph needed).

:func:`bag_stereo_keyframes` reads any ZED-layout bag (raw or ``/compressed`` image topics; the
pairing and decoding of ``osiris_ros.odometry.offline``) and keeps one rectified pair (colour as
recorded) every ``every_m`` metres of travel along ``/ground_truth/odom`` (keyframe_node's
translation rule on the true trajectory) or, in a bag without ground truth, every ``stride``-th
pair. A simulated run's keyframes carry the true pose, so that :func:`render_truth` renders the
simulator's exact depth and class image at the left camera (``perception/sim_truth.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from osiris_ros.odometry.features import to_gray
from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.playback.bag_source import BagSource


@dataclass
class StereoKeyframe:
    stamp_ns: int
    left: np.ndarray  # rectified, as decoded: BGR / BGRA / grey uint8
    right: np.ndarray
    T_odom_base: np.ndarray | None  # ground-truth base_link pose at the stamp, when the bag has one

    @property
    def left_gray(self) -> np.ndarray:
        return to_gray(self.left)

    @property
    def right_gray(self) -> np.ndarray:
        return to_gray(self.right)


def bag_stereo_keyframes(
    bag_dir: str | Path,
    every_m: float = 0.5,
    stride: int = 8,
    limit: int | None = None,
    topics: BagTopics | None = None,
) -> tuple[StereoCamera, Iterator[StereoKeyframe]]:
    """The bag's stereo camera and an iterator over its keyframes (see module docstring)."""
    path = Path(bag_dir)
    if not path.exists():
        raise ValueError(f"bag {str(path)!r}: no such file or directory")
    topics = topics or BagTopics()
    with BagSource(path) as bag:
        camera = read_camera(bag, topics)
        has_truth = topics.ground_truth in {t.topic for t in bag.topics()}
        truth = dict(zip(*ground_truth(bag, topics.ground_truth), strict=True)) if has_truth else {}
    return camera, _keyframes(path, topics, truth, every_m, stride, limit)


def _keyframes(path: Path, topics: BagTopics, truth: dict[int, np.ndarray], every_m: float,
               stride: int, limit: int | None) -> Iterator[StereoKeyframe]:
    count, last, index = 0, None, -1
    with BagSource(path) as bag:
        for frame in stereo_frames(bag, topics, gray=False):
            index += 1
            pose = truth.get(frame.stamp_ns)
            if truth:
                if pose is None or (last is not None and np.linalg.norm(pose[:3, 3] - last) < every_m):
                    continue
                last = pose[:3, 3]
            elif index % stride:
                continue
            yield StereoKeyframe(frame.stamp_ns, frame.left, frame.right, pose)
            count += 1
            if limit is not None and count >= limit:
                return


def render_truth(farm_dir: str | Path, camera: StereoCamera, keyframe: StereoKeyframe,
                 view: str = "left", _cache: dict = {}) -> tuple[np.ndarray, np.ndarray]:  # noqa: B006
    """Exact (z-depth [m] NaN = sky, class ids) of a simulated run at the keyframe's left camera, or
    at its right one (``view="right"``: the left optical frame moved by the baseline along its x)."""
    if view not in ("left", "right"):
        raise ValueError(f"render_truth: view={view!r}: expected 'left' or 'right'")
    from osiris_ros.perception.sim_truth import SimulatorTruth

    if keyframe.T_odom_base is None:
        raise ValueError("render_truth: the keyframe has no ground-truth pose "
                         "(a bag without /ground_truth/odom)")
    key = str(Path(farm_dir).resolve())
    if key not in _cache:
        _cache[key] = SimulatorTruth(farm_dir)
    truth = _cache[key]
    T_odom_cam = keyframe.T_odom_base @ truth.farm.T_base_camera  # noqa: N806
    if view == "right":
        T_odom_cam = T_odom_cam.copy()  # noqa: N806
        T_odom_cam[:3, 3] += T_odom_cam[:3, 0] * camera.baseline
    return truth.render(T_odom_cam, camera)
