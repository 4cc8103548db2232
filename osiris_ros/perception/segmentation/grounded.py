"""The ``grounded`` backend: Grounding DINO boxes from the prompts, SAM masks inside the boxes (ONNX).

This is the paper's prompt-guided segmenter (III-A) for users who have the public exports; no weights
ship with Osiris. Supported signatures (checked at load; T = text tokens, Q = queries):

Grounding DINO (Liu et al., 2023), the export of IDEA-Research's model with its text masks as inputs
(``grounding_model``)
  inputs  ``img`` float32 (1, 3, H, W) RGB, ImageNet mean/std normalised (H, W from the model if
          static, else shorter side 800, longer <= 1333); ``input_ids`` int64 (1, T);
          ``attention_mask`` bool (1, T); ``position_ids`` int64 (1, T); ``token_type_ids`` int64
          (1, T); ``text_token_mask`` bool (1, T, T)
  outputs ``logits`` float32 (1, Q, 256) token logits (sigmoid = probability), ``boxes`` float32
          (1, Q, 4) normalised (cx, cy, w, h)
  The caption is the prompts joined as ``"p1 . p2 . p3 ."`` (lower case), tokenised with BERT
  uncased WordPiece (``grounding_vocab``, default the shipped bert-base-uncased vocabulary of
  MiniLM, which is the same 30522-token list); ``position_ids`` restart at each phrase and
  ``text_token_mask`` lets tokens attend within their phrase only, as in the reference code
  (``generate_masks_with_special_tokens_and_transfer_map``).
  A box is kept when its best token probability >= ``box_threshold``; it belongs to the prompt whose
  tokens have the highest probability, if that is >= ``text_threshold``.

Segment Anything (Kirillov et al., 2023)
  encoder (``sam_encoder``): input ``image`` or ``input_image`` float32 (1, 3, 1024, 1024): RGB
          0-255, longest side resized to 1024, normalised with SAM's pixel mean (123.675, 116.28,
          103.53) / std (58.395, 57.12, 57.375), zero-padded right/bottom; output
          ``image_embeddings`` float32 (1, 256, 64, 64)
  decoder (``sam_decoder``), the official ``scripts/export_onnx_model.py`` export: inputs
          ``image_embeddings`` (1, 256, 64, 64), ``point_coords`` float32 (1, N, 2) in the
          1024-frame, ``point_labels`` float32 (1, N), ``mask_input`` (1, 1, 256, 256),
          ``has_mask_input`` (1,), ``orig_im_size`` float32 (2,) = (H, W); outputs ``masks``
          (1, K, H, W) logits (> 0 = inside), ``iou_predictions`` (1, K)
  Each box is given as its two corners (labels 2, 3) plus the padding point (0, 0) with label -1;
  the mask with the best predicted IoU is kept, and only inside its box.

Class image: masks are painted in increasing box score (the most confident wins), each with the class
its prompt matched (``prompts.py``); pixels no mask covers are 0 (unknown).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from osiris_ros.perception.onnx_model import OnnxModel
from osiris_ros.perception.segmentation.base import SegmentationConfig, SegmentationInput, require_image
from osiris_ros.perception.segmentation.prompts import PromptTable
from osiris_ros.perception.segmentation.text_encoder import VOCAB, WordPieceTokenizer

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
SAM_MEAN = np.array([123.675, 116.28, 103.53], np.float32)
SAM_STD = np.array([58.395, 57.12, 57.375], np.float32)
SAM_SIZE = 1024
GDINO_INPUTS = {
    "img": 4,
    "input_ids": 2,
    "attention_mask": 2,
    "position_ids": 2,
    "token_type_ids": 2,
    "text_token_mask": 3,
}
DECODER_INPUTS = {
    "image_embeddings": 4,
    "point_coords": 3,
    "point_labels": 2,
    "mask_input": 4,
    "has_mask_input": 1,
    "orig_im_size": 1,
}


@dataclass(frozen=True)
class Caption:
    """Grounding DINO's text inputs for a prompt list, and each prompt's token span."""

    text: str
    input_ids: np.ndarray  # (1, T) int64
    position_ids: np.ndarray  # (1, T) int64
    text_token_mask: np.ndarray  # (1, T, T) bool
    spans: tuple[tuple[int, int], ...]  # [start, end) token range of each prompt


@dataclass(frozen=True)
class Detection:
    box: tuple[float, float, float, float]  # x0, y0, x1, y1 pixels of the input image
    score: float
    prompt: int  # index into the prompt list


def build_caption(prompts: list[str], tokenizer: WordPieceTokenizer, max_tokens: int = 256) -> Caption:
    """``"p1 . p2 ."`` tokenised, with phrase-restarting position ids and the phrase attention mask."""
    ids = [tokenizer.cls]
    spans = []
    dot = tokenizer.vocab["."]
    for p in prompts:
        start = len(ids)
        ids.extend(i for w in tokenizer.basic_tokens(p) for i in tokenizer.wordpieces(w))
        spans.append((start, len(ids)))
        ids.append(dot)
    ids.append(tokenizer.sep)
    if len(ids) > max_tokens:
        raise ValueError(f"grounded: the prompts make {len(ids)} tokens, more than the model's {max_tokens}")
    t = len(ids)
    special = {tokenizer.cls, tokenizer.sep, dot, tokenizer.vocab.get("?", -1)}
    mask = np.zeros((t, t), bool)
    pos = np.zeros(t, np.int64)
    prev = 0
    for col in (c for c, i in enumerate(ids) if i in special):
        if col in (0, t - 1):
            mask[col, col] = True
        else:
            mask[prev + 1 : col + 1, prev + 1 : col + 1] = True
            pos[prev + 1 : col + 1] = np.arange(col - prev)
        prev = col
    text = " . ".join(p.lower() for p in prompts) + " ."
    return Caption(text, np.array([ids], np.int64), pos[None], mask[None], tuple(spans))


def _model_hw(model: OnnxModel, name: str) -> tuple[int, int] | None:
    shape = model.inputs[name].shape
    h, w = shape[2], shape[3]
    return (h, w) if isinstance(h, int) and isinstance(w, int) else None


class GroundedSegmenter:
    streams = ("left",)

    def __init__(self, prompts: PromptTable, config: SegmentationConfig) -> None:
        for name in ("grounding_model", "sam_encoder", "sam_decoder"):
            if not getattr(config, name):
                raise ValueError(
                    f"backend grounded: parameter {name} is empty: give the path of the ONNX export"
                )
        self.table = prompts
        self.prompts = [m.prompt for m in prompts.matches]
        self.class_of = np.array([m.class_id for m in prompts.matches], np.uint8)
        self.box_threshold, self.text_threshold = config.box_threshold, config.text_threshold
        self.gdino = OnnxModel(config.grounding_model, config.threads, require_card=False)
        self.gdino.require(GDINO_INPUTS, ["logits", "boxes"], "Grounding DINO model")
        self.encoder = OnnxModel(config.sam_encoder, config.threads, require_card=False)
        self.enc_input = next((n for n in ("image", "input_image") if n in self.encoder.inputs), None)
        if self.enc_input is None:
            raise ValueError(
                f"SAM encoder {self.encoder.path}: no input 'image' or 'input_image' "
                f"(has {sorted(self.encoder.inputs)})"
            )
        self.encoder.require({self.enc_input: 4}, ["image_embeddings"], "SAM encoder")
        self.decoder = OnnxModel(config.sam_decoder, config.threads, require_card=False)
        self.decoder.require(DECODER_INPUTS, ["masks", "iou_predictions"], "SAM decoder")
        vocab = Path(config.grounding_vocab) if config.grounding_vocab else VOCAB
        self.caption = build_caption(self.prompts, WordPieceTokenizer(vocab))
        self.gdino_hw = _model_hw(self.gdino, "img")

    # --- Grounding DINO ---------------------------------------------------------------------------
    def gdino_feeds(self, image_bgr: np.ndarray) -> dict[str, np.ndarray]:
        h, w = image_bgr.shape[:2]
        if self.gdino_hw is not None:
            th, tw = self.gdino_hw
        else:
            s = min(800.0 / min(h, w), 1333.0 / max(h, w))
            th, tw = int(round(h * s)), int(round(w * s))
        rgb = cv2.resize(image_bgr, (tw, th), interpolation=cv2.INTER_LINEAR)[..., ::-1]
        x = ((rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]
        c = self.caption
        return {
            "img": np.ascontiguousarray(x, np.float32),
            "input_ids": c.input_ids,
            "attention_mask": np.ones_like(c.input_ids, bool),
            "position_ids": c.position_ids,
            "token_type_ids": np.zeros_like(c.input_ids),
            "text_token_mask": c.text_token_mask,
        }

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        """Boxes whose best token passes ``box_threshold``, each given to its best-scoring prompt."""
        logits, boxes = self.gdino.run(self.gdino_feeds(image_bgr), ["logits", "boxes"])
        return self.decode_detections(logits[0], boxes[0], image_bgr.shape[:2])

    def decode_detections(
        self, logits: np.ndarray, boxes: np.ndarray, hw: tuple[int, int]
    ) -> list[Detection]:
        t = self.caption.input_ids.shape[1]
        prob = 1.0 / (1.0 + np.exp(-logits[:, :t].astype(np.float64)))
        h, w = hw
        out = []
        for q in np.flatnonzero(prob.max(axis=1) >= self.box_threshold):
            per_prompt = np.array([prob[q, a:b].max() if b > a else 0.0 for a, b in self.caption.spans])
            k = int(per_prompt.argmax())
            if per_prompt[k] < self.text_threshold:
                continue
            cx, cy, bw, bh = boxes[q].astype(np.float64)
            x0, x1 = np.clip([(cx - bw / 2) * w, (cx + bw / 2) * w], 0, w)
            y0, y1 = np.clip([(cy - bh / 2) * h, (cy + bh / 2) * h], 0, h)
            if x1 - x0 >= 1 and y1 - y0 >= 1:
                out.append(Detection((float(x0), float(y0), float(x1), float(y1)), float(prob[q].max()), k))
        return out

    # --- SAM ---------------------------------------------------------------------------------------
    def embed_image(self, image_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """SAM image embedding and the resize scale to the 1024 frame."""
        h, w = image_bgr.shape[:2]
        s = SAM_SIZE / max(h, w)
        nh, nw = int(round(h * s)), int(round(w * s))
        rgb = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)[..., ::-1].astype(np.float32)
        x = np.zeros((SAM_SIZE, SAM_SIZE, 3), np.float32)
        x[:nh, :nw] = (rgb - SAM_MEAN) / SAM_STD
        emb = self.encoder.run({self.enc_input: x.transpose(2, 0, 1)[None].copy()}, ["image_embeddings"])[0]
        return emb, s

    def mask(
        self, embedding: np.ndarray, scale: float, box: tuple[float, ...], hw: tuple[int, int]
    ) -> np.ndarray:
        """Boolean (H, W) mask of the box prompt (best predicted IoU), cut to the box."""
        x0, y0, x1, y1 = box
        coords = np.array([[[x0, y0], [x1, y1], [0.0, 0.0]]], np.float32) * np.float32(scale)
        feeds = {
            "image_embeddings": embedding,
            "point_coords": coords,
            "point_labels": np.array([[2.0, 3.0, -1.0]], np.float32),
            "mask_input": np.zeros((1, 1, 256, 256), np.float32),
            "has_mask_input": np.zeros(1, np.float32),
            "orig_im_size": np.array(hw, np.float32),
        }
        masks, iou = self.decoder.run(feeds, ["masks", "iou_predictions"])
        if masks.shape[-2:] != tuple(hw):
            raise ValueError(f"SAM decoder: masks {masks.shape} are not of orig_im_size {hw}")
        m = masks[0, int(np.argmax(iou[0]))] > 0.0
        inside = np.zeros(hw, bool)
        inside[int(y0) : int(np.ceil(y1)), int(x0) : int(np.ceil(x1))] = True
        return m & inside

    def segment(self, frame: SegmentationInput) -> np.ndarray:
        img = require_image(frame, "grounded segmentation")
        hw = img.shape[:2]
        labels = np.zeros(hw, np.uint8)
        detections = sorted(self.detect(img), key=lambda d: d.score)
        if not detections:
            return labels
        emb, scale = self.embed_image(img)
        for det in detections:
            labels[self.mask(emb, scale, det.box, hw)] = self.class_of[det.prompt]
        return labels
