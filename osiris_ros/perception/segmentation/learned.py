"""The ``learned`` backend: our own small U-Net (``unet.py``), run by onnxruntime.

The image is resized to the network's input (its model card: 256x144 RGB in [0, 1]; a model with
dynamic height and width gets the same number of pixels at the image's own aspect ratio, in
multiples of 16, so a 4:3 photo is not squashed), the class
logits are resized back to the image bilinearly and the arg-max is taken there, so class borders
are sub-sampled at the image's resolution rather than blown-up blocks. Classes that no prompt
matched are output as 0 (``prompts.py``). Trained on domain-randomised generator images by
``scripts/train_segmentation.py``; the card's sha256 is checked at load.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from osiris_ros.perception.onnx_model import OnnxModel
from osiris_ros.perception.segmentation.base import SegmentationInput, require_image
from osiris_ros.perception.segmentation.prompts import PromptTable
from osiris_ros.semantics import CLASSES

DEFAULT_MODEL = Path(__file__).resolve().parents[3] / "models" / "segmentation_unet.onnx"


class LearnedSegmenter:
    streams = ("left",)

    def __init__(self, prompts: PromptTable, model: str | Path = "", threads: int = 1) -> None:
        self.model = OnnxModel(model or DEFAULT_MODEL, threads=threads)
        card = self.model.card or {}
        names = card.get("classes")
        if names != [c.name for c in CLASSES][: len(names or [])]:
            raise ValueError(
                f"segmentation model {self.model.path}: card classes {names} are not osiris_ros.semantics' "
                f"{[c.name for c in CLASSES]}"
            )
        shape = card["input"]["shape"]
        self.size = (int(shape[3]), int(shape[2]))  # nominal (width, height)
        dims = self.model.inputs[card["input"]["name"]].shape
        self.dynamic = not (isinstance(dims[2], int) and isinstance(dims[3], int))
        self.lut = prompts.lut()
        self.input_name = card["input"]["name"]

    def input_size(self, width: int, height: int) -> tuple[int, int]:
        """Network input (width, height) for an image: the nominal size, or its pixel count at the
        image's aspect ratio in multiples of 16 if the model takes any size."""
        if not self.dynamic:
            return self.size
        s = np.sqrt(self.size[0] * self.size[1] / (width * height))
        return max(16, int(round(width * s / 16)) * 16), max(16, int(round(height * s / 16)) * 16)

    def logits(self, image_bgr: np.ndarray) -> np.ndarray:
        """(C, h, w) float32 logits at the network's resolution."""
        size = self.input_size(image_bgr.shape[1], image_bgr.shape[0])
        small = cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA)
        x = small[..., ::-1].astype(np.float32).transpose(2, 0, 1)[None] * np.float32(1.0 / 255.0)
        return self.model.run({self.input_name: np.ascontiguousarray(x)})[0][0]

    def segment(self, frame: SegmentationInput) -> np.ndarray:
        img = require_image(frame, "learned segmentation")
        h, w = img.shape[:2]
        logits = self.logits(img).transpose(1, 2, 0)  # (h, w, C)
        if logits.shape[:2] != (h, w):
            logits = cv2.resize(logits, (w, h), interpolation=cv2.INTER_LINEAR)
        return self.lut[logits.argmax(axis=2).astype(np.uint8)]
