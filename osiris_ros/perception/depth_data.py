"""Stereo keyframes of a recorded bag, for depth training and evaluation (no ROS graph needed).

:func:`bag_stereo_keyframes` reads any ZED-layout bag (raw or ``/compressed`` image topics; the
pairing and decoding of ``osiris_ros.odometry.offline``) and keeps one rectified pair (colour as
recorded) every ``every_m`` metres of travel along ``/ground_truth/odom`` (keyframe_node's
translation rule on the true trajectory) or, in a bag without ground truth, every ``stride``-th
pair. A simulated run's keyframes carry the true pose, so that :func:`render_truth` renders the
simulator's exact depth and class image at the left camera (``perception/sim_truth.py``).

:func:`random_farm_pairs` is the bag-free data step: stereo pairs of domain-randomised generator
farms (the segmentation's random farms, textures, camera poses and camera photometry,
``perception/segmentation/training_data.py``) through the ZED 2i at VGA, with the exact disparity of
both views. :func:`stack_pairs` packs either kind for ``scripts/train_depth.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from osiris_ros.odometry.features import to_gray
from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.perception.multiview_depth import MultiViewDepth
from osiris_ros.perception.stereo_depth import StereoDepth
from osiris_ros.playback.bag_source import BagSource

IMAGE_KEYS = ("left", "right")  # uint8 RGB (3, H, W); the other keys of a pair are float16 (1, H, W)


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
                 view: str = "left") -> tuple[np.ndarray, np.ndarray]:
    """Exact (z-depth [m] NaN = sky, class ids) of a simulated run at the keyframe's left camera, or
    at its right one (``view="right"``: the left optical frame moved by the baseline along its x)."""
    if view not in ("left", "right"):
        raise ValueError(f"render_truth: view={view!r}: expected 'left' or 'right'")
    T_odom_cam = true_camera_pose(farm_dir, keyframe)  # noqa: N806
    if view == "right":
        T_odom_cam[:3, 3] += T_odom_cam[:3, 0] * camera.baseline
    return _simulator(farm_dir).render(T_odom_cam, camera)


def true_camera_pose(farm_dir: str | Path, keyframe: StereoKeyframe) -> np.ndarray:
    """The keyframe's true left optical frame in odom (its ground-truth base pose and the farm's mount)."""
    if keyframe.T_odom_base is None:
        raise ValueError("the keyframe has no ground-truth pose (a bag without /ground_truth/odom)")
    return keyframe.T_odom_base @ _simulator(farm_dir).farm.T_base_camera


def sgbm_multiview_depth(farm_dir: str | Path, camera: StereoCamera,
                         stereo: StereoDepth) -> Callable[[StereoKeyframe], np.ndarray]:
    """SGBM depth filled by the plane sweep over the previous keyframes (``perception/
    multiview_depth.py``, as depth_node's ``multiview.enabled``), at the keyframes' true camera poses:
    stateful, so the keyframes must come in order."""
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1]])  # noqa: N806
    sweep = MultiViewDepth(K, camera.width, camera.height, baseline=camera.baseline)

    def estimate(k: StereoKeyframe) -> np.ndarray:
        return sweep.fill_sgbm(stereo, stereo.depth(k.left, k.right), k.left, true_camera_pose(farm_dir, k),
                               k.right)

    return estimate


def _simulator(farm_dir: str | Path, _cache: dict = {}):  # noqa: B006
    """The farm's SimulatorTruth, loaded once per directory."""
    from osiris_ros.perception.sim_truth import SimulatorTruth

    key = str(Path(farm_dir).resolve())
    if key not in _cache:
        _cache[key] = SimulatorTruth(farm_dir)
    return _cache[key]


def rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """BGR/BGRA/grey uint8 -> RGB uint8 (3,H,W) at ``size`` (W, H)."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)[:, :, ::-1]
    return np.ascontiguousarray(small.transpose(2, 0, 1))


def share_map(disparity_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Disparity [px] at full width (NaN = unknown) -> disparity share of width at ``size``, 0 = unknown."""
    share = np.nan_to_num(disparity_px / disparity_px.shape[1], nan=0.0).astype(np.float32)
    return cv2.resize(share, size, interpolation=cv2.INTER_NEAREST)[None]


def stack_pairs(pairs: dict[str, list]) -> dict[str, np.ndarray]:
    """Per-pair lists -> arrays (images uint8, targets float16 shares, 0 = unknown); empty lists dropped."""
    return {k: np.stack(v).astype(np.uint8 if k in IMAGE_KEYS else np.float16) for k, v in pairs.items() if v}


def training_camera(size: tuple[int, int]):
    """The ZED 2i at VGA (``sim.camera``) resampled to ``size`` (W, H): what the net sees of a keyframe
    (rendered at the net's size, pixels as stretched by the resize)."""
    from osiris_ros.sim.camera import StereoCamera as SimCamera

    vga = SimCamera.zed2i("vga")
    sx, sy = size[0] / vga.width, size[1] / vga.height
    return SimCamera(size[0], size[1], vga.fx * sx, vga.fy * sy, (vga.cx + 0.5) * sx - 0.5,
                     (vga.cy + 0.5) * sy - 0.5, vga.baseline)


def random_farm_pairs(seed: int, views: int, size: tuple[int, int]) -> dict[str, np.ndarray]:
    """``views`` stereo pairs of the random farm ``seed`` at ``size`` (W, H) through
    :func:`training_camera`: images after one camera photometry shared by both views (each with its own
    noise), exact disparity shares of both views (``truth``, ``truth_right``); no proxy labels (0)."""
    from osiris_ros.perception.segmentation import training_data as rnd

    camera = training_camera(size)
    rng = np.random.default_rng([seed, 1])
    out: dict[str, list] = {"left": [], "right": [], "proxy": [], "truth": [], "truth_right": []}
    for frame in rnd.render_random_views(seed, views, camera):
        photometry = rnd.draw_photometry(rng, np.union1d(frame.labels, frame.right_labels))
        for key, image, labels in (("left", frame.left, frame.labels),
                                   ("right", frame.right, frame.right_labels)):
            out[key].append(rgb(rnd.apply_photometry(photometry, rng, image, labels), size))
        for key, z in (("truth", frame.depth), ("truth_right", frame.right_depth)):
            out[key].append(share_map(camera.fx * camera.baseline / z, size))
        out["proxy"].append(np.zeros_like(out["truth"][-1]))
    return stack_pairs(out)
