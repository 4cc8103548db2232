#!/usr/bin/env python3
"""Segment a folder of photos: one mono8 PNG of class ids per image (same stem) and a colour overlay.

    scripts/segment_images.py --images DIR --out DIR [--backend learned|vegetation|grounded]
                              [--prompts "blueberry bush" "dirt track" ...] [--model M.onnx] [--threads N]

For users checking the segmenter on their own photos. Class ids are those of osiris_ros/semantics.py
(0 unknown, 1 soil, 2 path, 3 plant, 4 fruit, 5 post, 6 sky, 7 grass); ``<stem>_overlay.jpg`` blends
the class colours over the photo. Photos have no depth, so ``vegetation`` runs on colour alone
(excess green + Otsu, sky by brightness). ``grounded`` takes --grounding-model, --sam-encoder,
--sam-decoder. The last line is JSON: images done, ms per image, class shares.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from osiris_ros.perception.segmentation import SegmentationConfig, SegmentationInput, make_segmenter  # noqa: E402
from osiris_ros.perception.segmentation.base import DEFAULT_PROMPTS  # noqa: E402
from osiris_ros.semantics import CLASSES, class_palette  # noqa: E402

SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


@dataclass(frozen=True)
class PhotoCamera:
    """A nominal pinhole (90 degree field of view) for photos without calibration."""

    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        f = self.width / 2.0
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1]])


def overlay(image: np.ndarray, labels: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    lut = class_palette()[:, ::-1]  # BGR, as the image
    return cv2.addWeighted(image, 1.0 - alpha, lut[labels], alpha, 0.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--backend", default="learned", choices=("learned", "vegetation", "grounded"))
    ap.add_argument("--prompts", nargs="+", default=list(DEFAULT_PROMPTS))
    ap.add_argument("--model", default="", help="learned: ONNX model with its card")
    ap.add_argument("--grounding-model", default="")
    ap.add_argument("--sam-encoder", default="")
    ap.add_argument("--sam-decoder", default="")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if not args.images.is_dir():
        print(f"--images {args.images}: not a directory", file=sys.stderr)
        return 2
    photos = sorted(p for p in args.images.iterdir() if p.suffix.lower() in SUFFIXES)
    if not photos:
        print(f"--images {args.images}: no images ({', '.join(sorted(SUFFIXES))})", file=sys.stderr)
        return 2
    try:
        seg, table = make_segmenter(
            SegmentationConfig(
                backend=args.backend,
                prompts=tuple(args.prompts),
                produce=(),
                traversable=(),
                threads=args.threads,
                model=args.model,
                grounding_model=args.grounding_model,
                sam_encoder=args.sam_encoder,
                sam_decoder=args.sam_decoder,
            )
        )
    except ValueError as exc:
        print(f"cannot start: {exc}", file=sys.stderr)
        return 2
    print(f"prompts: {table.describe()}")
    args.out.mkdir(parents=True, exist_ok=True)
    counts = np.zeros(256, np.int64)
    done, seconds = 0, 0.0
    for path in photos:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            print(f"{path}: cannot be read as an image, skipped", file=sys.stderr)
            continue
        t0 = time.perf_counter()
        labels = seg.segment(SegmentationInput(PhotoCamera(image.shape[1], image.shape[0]), image))
        seconds += time.perf_counter() - t0
        cv2.imwrite(str(args.out / f"{path.stem}.png"), labels)
        cv2.imwrite(str(args.out / f"{path.stem}_overlay.jpg"), overlay(image, labels))
        counts += np.bincount(labels.ravel(), minlength=256)
        done += 1
    share = {c.name: round(float(counts[c.id] / max(counts.sum(), 1)), 4) for c in CLASSES}
    print(
        json.dumps({"images": done, "ms_per_image": round(1000 * seconds / max(done, 1), 1), "share": share})
    )
    return 0 if done else 2


if __name__ == "__main__":
    sys.exit(main())
