"""The one interface of the segmentation backends, and their configuration.

A backend is built once from :class:`SegmentationConfig` (``make_segmenter`` in ``__init__.py``) and
then called per keyframe with a :class:`SegmentationInput`; it returns a uint8 (H, W) image of
``osiris_ros.semantics`` class ids at the input's resolution. ``streams`` names the keyframe streams
it needs (``left`` image, ``depth``, ``pose``), so the node subscribes to those only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from osiris_ros.settings import setting

BACKENDS = ("learned", "vegetation", "grounded", "ground_truth")
DEFAULT_PROMPTS = (
    "blueberry bush",
    "grapevine",
    "ripe berries",
    "dirt track",
    "trellis post",
    "bare soil",
    "grass",
    "sky",
)


@dataclass(frozen=True)
class SegmentationInput:
    """One keyframe as the backends see it (``camera``: anything with width, height and 3x3 K)."""

    camera: Any
    image: np.ndarray | None = None  # (H, W, 3) uint8 BGR
    depth: np.ndarray | None = None  # (H, W) float32 z-depth metres, NaN = unknown
    pose: np.ndarray | None = None  # 4x4 left optical frame in odom


@dataclass(frozen=True)
class SegmentationConfig:
    """segmentation_node's parameters (``config/osiris.yaml``)."""

    backend: str = setting("learned", "segmentation backend", choices=BACKENDS)
    prompts: tuple[str, ...] = setting(
        DEFAULT_PROMPTS, "the user's words for the classes to label; each must match a class"
    )
    produce: tuple[str, ...] = setting(
        ("blueberry bush", "grapevine", "ripe berries"), "prompts whose class is produce (plant objects)"
    )
    traversable: tuple[str, ...] = setting(("dirt track", "grass"), "prompts whose class is drivable ground")
    threads: int = setting(1, "onnxruntime intra-op threads", lo=1)
    model: str = setting("", "learned: ONNX U-Net with its model card ('' = models/segmentation_unet.onnx)")
    farm_dir: str = setting("", "ground_truth: the simulated run's farm model (OUT/farm)")
    grounding_model: str = setting("", "grounded: Grounding DINO ONNX export")
    sam_encoder: str = setting("", "grounded: SAM image encoder ONNX")
    sam_decoder: str = setting("", "grounded: SAM mask decoder ONNX")
    grounding_vocab: str = setting("", "grounded: BERT vocab.txt of the text tower ('' = the shipped one)")
    box_threshold: float = setting(0.35, "grounded: minimum box score", lo=0.0, hi=1.0)
    text_threshold: float = setting(0.25, "grounded: minimum token score of a box's phrase", lo=0.0, hi=1.0)
    ground_tolerance: float = setting(
        0.15, "vegetation: m above the RANSAC ground plane still ground", lo=0.0, lo_open=True
    )
    min_exg: float = setting(0.03, "vegetation: floor of the Otsu excess-green threshold", lo=-1.0, hi=2.0)
    max_range: float = setting(20.0, "vegetation: m; farther depth is not used", lo=0.0, lo_open=True)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"parameter backend={self.backend!r}: expected one of {BACKENDS}")
        if self.threads < 1:
            raise ValueError(f"parameter threads={self.threads}: expected >= 1")
        for name in ("produce", "traversable"):
            extra = [p for p in getattr(self, name) if p not in self.prompts]
            if extra:
                raise ValueError(f"parameter {name}: {extra} are not among the prompts {list(self.prompts)}")


class Segmenter(Protocol):
    streams: tuple[str, ...]

    def segment(self, frame: SegmentationInput) -> np.ndarray:
        """uint8 (H, W) class ids."""
        ...


def require_image(frame: SegmentationInput, what: str) -> np.ndarray:
    img = frame.image
    if img is None or img.ndim != 3 or img.shape[2] < 3 or img.dtype != np.uint8:
        shape = None if img is None else (img.shape, img.dtype)
        raise ValueError(f"{what}: expected a (H, W, 3) uint8 BGR image, got {shape}")
    return np.ascontiguousarray(img[..., :3])
