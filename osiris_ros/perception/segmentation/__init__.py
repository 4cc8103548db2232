"""Prompt-driven semantic segmentation of keyframes (paper III-A): one interface, four backends.

``make_segmenter(config)`` builds the backend ``config.backend`` names (``base.SegmentationConfig``):

* ``learned`` (default) — our own small U-Net, ONNX (``learned.py``, trained by
  ``scripts/train_segmentation.py`` on domain-randomised generator images);
* ``grounded`` — Grounding DINO boxes from the prompts, SAM masks inside them, both ONNX exports the
  user brings (``grounded.py`` documents the signatures);
* ``vegetation`` — no model: excess green + Otsu, RANSAC ground plane from the keyframe depth;
* ``ground_truth`` — the simulator's exact classes (tests, ``farm_dir``).

The prompts (the user's words) are matched to classes by sentence embeddings (``prompts.py``); a
prompt that matches no class is a start-up error. Every backend returns uint8 class ids of
``osiris_ros.semantics`` at the keyframe's resolution.
"""

from __future__ import annotations

from osiris_ros.perception.segmentation.base import (
    BACKENDS,
    SegmentationConfig,
    SegmentationInput,
    Segmenter,
)
from osiris_ros.perception.segmentation.prompts import PromptTable, match_prompts

__all__ = [
    "BACKENDS",
    "GroundTruthSegmenter",
    "SegmentationConfig",
    "SegmentationInput",
    "Segmenter",
    "PromptTable",
    "make_segmenter",
]


class GroundTruthSegmenter:
    """The simulator's exact class image at ``frame.pose``, which the node sets to the camera's true
    pose (``perception/sim_truth.py``)."""

    streams = ("pose",)

    def __init__(self, prompts: PromptTable, farm_dir: str) -> None:
        from osiris_ros.perception.sim_truth import SimulatorTruth

        try:
            self.truth = SimulatorTruth(farm_dir)
        except (OSError, KeyError) as exc:  # a directory that is not a farm model
            raise ValueError(f"farm_dir={farm_dir!r}: not a farm model directory (OUT/farm): {exc}") from exc
        self.lut = prompts.lut()

    def segment(self, frame: SegmentationInput) -> object:
        if frame.pose is None:
            raise ValueError("ground_truth segmentation: the keyframe has no pose")
        return self.lut[self.truth.render(frame.pose, frame.camera)[1]]


def make_segmenter(config: SegmentationConfig, encoder=None) -> tuple[Segmenter, PromptTable]:
    """The backend of ``config`` and the prompt table it uses (ValueError: one line, what is wrong)."""
    if encoder is None:
        from osiris_ros.perception.segmentation.text_encoder import shared_encoder

        encoder = shared_encoder()
    table = match_prompts(config.prompts, encoder)
    if config.backend == "learned":
        from osiris_ros.perception.segmentation.learned import LearnedSegmenter

        return LearnedSegmenter(table, config.model, config.threads), table
    if config.backend == "vegetation":
        from osiris_ros.perception.segmentation.vegetation import VegetationSegmenter

        return VegetationSegmenter(table, config.ground_tolerance, config.min_exg, config.max_range), table
    if config.backend == "grounded":
        from osiris_ros.perception.segmentation.grounded import GroundedSegmenter

        return GroundedSegmenter(table, config), table
    return GroundTruthSegmenter(table, config.farm_dir), table
