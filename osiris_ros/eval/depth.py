"""Depth-map metrics against ground truth (Eigen et al., NIPS 2014; the KITTI depth benchmark).

All figures are over the pixels whose true depth is finite and within ``max_range``; an estimate
that is NaN there counts against ``coverage`` only, never against the error figures:
``abs_rel`` the median of |z - z*| / z*, ``bad_delta`` the share with max(z/z*, z*/z) >= 1.25
(1 - the δ<1.25 accuracy), ``plant_off`` the share of produce pixels (perfect semantics) whose depth
is off by more than ``plant_tolerance`` metres -- those are the labels a fusion throws off the plant;
``far_plant_within`` the share of produce pixels whose true depth is within ``FAR_BAND`` (the far
planting lines seen through the near one's gaps) that have an estimate within ``plant_tolerance``
(unknown counts as not within).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

DELTA = 1.25
FAR_BAND = (4.5, 8.0)  # m, true depth of the "far plant" pixels


@dataclass
class DepthErrors:
    """Per-pixel error samples of one or more depth maps, accumulated for pooled figures."""

    abs_rel: np.ndarray  # |z - z*| / z* of every pixel with both depths
    ratio: np.ndarray  # max(z/z*, z*/z) of the same pixels
    plant_abs: np.ndarray  # |z - z*| [m] of the produce pixels with both depths
    known: int  # pixels with a true depth within range
    plant_known: int  # produce pixels among them
    far_plant_abs: np.ndarray | None = None  # |z - z*| [m] of produce pixels in FAR_BAND, inf = unknown

    @classmethod
    def concatenate(cls, parts: Iterable[DepthErrors]) -> DepthErrors:
        parts = list(parts)
        if not parts:
            raise ValueError("DepthErrors.concatenate: no depth maps")
        far = [p.far_plant_abs for p in parts if p.far_plant_abs is not None]
        return cls(np.concatenate([p.abs_rel for p in parts]), np.concatenate([p.ratio for p in parts]),
                   np.concatenate([p.plant_abs for p in parts]), sum(p.known for p in parts),
                   sum(p.plant_known for p in parts), np.concatenate(far) if far else None)


@dataclass
class DepthFigures:
    abs_rel_median: float
    abs_rel_mean: float
    bad_delta: float  # share with δ >= 1.25
    coverage: float  # share of known pixels with an estimate
    plant_off: float  # share of produce pixels with an estimate off by > plant_tolerance
    plant_coverage: float
    far_plant_within: float  # share of produce pixels in FAR_BAND with an estimate within plant_tolerance
    pixels: int
    plant_pixels: int

    def as_dict(self, digits: int = 4) -> dict:
        return {k: round(v, digits) if isinstance(v, float) else v for k, v in asdict(self).items()}


def depth_errors(estimate: np.ndarray, truth: np.ndarray, labels: np.ndarray | None = None,
                 produce_ids: Collection[int] = (), max_range: float = 10.0) -> DepthErrors:
    """Error samples of one z-depth map (metres, NaN = unknown) against the true one."""
    if estimate.shape != truth.shape or (labels is not None and labels.shape != truth.shape):
        raise ValueError(f"depth_errors: estimate {estimate.shape}, truth {truth.shape} and labels "
                         f"{None if labels is None else labels.shape} must have one shape")
    known = np.isfinite(truth) & (truth > 0) & (truth <= max_range)
    both = known & np.isfinite(estimate) & (estimate > 0)
    z, zt = estimate[both].astype(np.float64), truth[both].astype(np.float64)
    plant = np.isin(labels, list(produce_ids)) if labels is not None else np.zeros_like(known)
    pb = plant & both
    far = plant & known & (truth >= FAR_BAND[0]) & (truth <= FAR_BAND[1])
    far_abs = np.abs(estimate[far].astype(np.float64) - truth[far])
    return DepthErrors(np.abs(z - zt) / zt, np.maximum(z / zt, zt / z),
                       np.abs(estimate[pb].astype(np.float64) - truth[pb]), int(known.sum()),
                       int((plant & known).sum()), np.where(np.isfinite(far_abs), far_abs, np.inf))


def depth_figures(errors: DepthErrors, plant_tolerance: float = 0.3) -> DepthFigures:
    """Pooled figures (see the module docstring) of accumulated error samples."""
    n, npl = len(errors.abs_rel), len(errors.plant_abs)
    nan = float("nan")
    return DepthFigures(
        abs_rel_median=float(np.median(errors.abs_rel)) if n else nan,
        abs_rel_mean=float(np.mean(errors.abs_rel)) if n else nan,
        bad_delta=float(np.mean(errors.ratio >= DELTA)) if n else nan,
        coverage=n / errors.known if errors.known else nan,
        plant_off=float(np.mean(errors.plant_abs > plant_tolerance)) if npl else nan,
        plant_coverage=npl / errors.plant_known if errors.plant_known else nan,
        far_plant_within=(float(np.mean(errors.far_plant_abs <= plant_tolerance))
                          if errors.far_plant_abs is not None and len(errors.far_plant_abs) else nan),
        pixels=n, plant_pixels=npl,
    )


def evaluate_depth(estimate: Callable[[Any], np.ndarray], keyframes: Sequence[Any],
                   truths: Sequence[tuple[np.ndarray, np.ndarray]],
                   produce_ids: Collection[int] | None = None, max_range: float = 10.0,
                   plant_tolerance: float = 0.3) -> dict:
    """Pooled figures of ``estimate(keyframe) -> z-depth`` over keyframes with their true (depth,
    labels), plus the mean milliseconds per keyframe of ``estimate``."""
    if produce_ids is None:
        from osiris_ros.semantics import PRODUCE_IDS as produce_ids
    errors, seconds = [], 0.0
    for keyframe, (depth, labels) in zip(keyframes, truths, strict=True):
        t0 = time.perf_counter()
        z = estimate(keyframe)
        seconds += time.perf_counter() - t0
        errors.append(depth_errors(z, depth, labels, produce_ids, max_range))
    figures = depth_figures(DepthErrors.concatenate(errors), plant_tolerance).as_dict()
    return {**figures, "ms_per_keyframe": round(1000 * seconds / max(len(keyframes), 1), 1)}
