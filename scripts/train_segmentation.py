#!/usr/bin/env python3
"""Train the learned segmenter (a ~0.5 M-parameter U-Net) on domain-randomised generator images.

    scripts/train_segmentation.py [--farms 60 --views 24 --steps 2500] [--out models/segmentation_unet.onnx]

Renders ``--farms`` random farms (``perception/segmentation/training_data.py``: random crops, shapes,
colours, sun, textures, cameras) at the network's input size, ``--views`` images each (cached in
``--data``), trains with class-weighted cross-entropy (Adam, cosine learning rate, horizontal flips,
random 1-1.5x windows of --crop size, photometric augmentation per batch: exposure, white balance,
per-class colour, blur, noise, JPEG),
validates on ``--val-farms`` held-out random farms, exports ONNX (opset 17, input ``image``
(1,3,H,W) RGB [0,1], output ``logits`` (1,C,H,W)) and writes the model card
(``<out>.json``: classes, input size, sha256, training data, validation IoU). Needs the ``[train]``
extra (torch, onnx). Run it under ``nice``; the full run takes ~15 min on two cores.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from osiris_ros.perception.segmentation.metrics import confusion, iou_table  # noqa: E402
from osiris_ros.perception.segmentation.training_data import (  # noqa: E402
    INPUT_SIZE,
    augment,
    render_farm_samples,
)
from osiris_ros.semantics import CLASSES  # noqa: E402

VAL_SEED0 = 900_000  # validation farms' seeds (training farms: seed0 + i, seed0 < VAL_SEED0)


def load_or_render(data: Path, seeds: list[int], views: int, log) -> tuple[np.ndarray, np.ndarray]:
    """Images (N,H,W,3) uint8 BGR and labels (N,H,W) uint8 of farms ``seeds``, cached per farm."""
    data.mkdir(parents=True, exist_ok=True)
    images, labels = [], []
    t0 = time.monotonic()
    for i, seed in enumerate(seeds):
        path = data / f"farm{seed}_v{views}_{INPUT_SIZE[0]}x{INPUT_SIZE[1]}.npz"
        if path.is_file():
            z = np.load(path)
            im, lab = z["images"], z["labels"]
        else:
            samples = render_farm_samples(seed, views)
            im = np.stack([s.image for s in samples])
            lab = np.stack([s.labels for s in samples])
            np.savez_compressed(path, images=im, labels=lab)
        images.append(im)
        labels.append(lab)
        if i % 10 == 0:
            log(f"farm {i + 1}/{len(seeds)} ({time.monotonic() - t0:.0f} s)")
    return np.concatenate(images), np.concatenate(labels)


def class_weights(labels: np.ndarray, n: int) -> np.ndarray:
    """Inverse square-root frequency, normalised to mean 1 over present classes, capped at 10."""
    freq = np.bincount(labels.ravel(), minlength=n).astype(np.float64) / labels.size
    w = np.where(freq > 0, 1.0 / np.sqrt(np.maximum(freq, 1e-6)), 0.0)
    w /= w[freq > 0].mean()
    return np.minimum(w, 10.0).astype(np.float32)


def random_crop(
    rng: np.random.Generator, image: np.ndarray, labels: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """A random window (1x to 1.5x ``size``) resized to ``size``, flipped left-right half the time.

    Training on windows is cheaper than on whole images and varies scale and context."""
    import cv2

    h, w = labels.shape
    s = rng.uniform(1.0, min(1.5, h / size[1], w / size[0]))
    cw, ch = int(size[0] * s), int(size[1] * s)
    x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    im = cv2.resize(image[y0 : y0 + ch, x0 : x0 + cw], size, interpolation=cv2.INTER_AREA)
    lab = cv2.resize(labels[y0 : y0 + ch, x0 : x0 + cw], size, interpolation=cv2.INTER_NEAREST)
    if rng.random() < 0.5:
        im, lab = im[:, ::-1], lab[:, ::-1]
    return im, lab


def to_tensor(torch, images_bgr: np.ndarray):
    rgb = images_bgr[..., ::-1].astype(np.float32) / 255.0
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(0, 3, 1, 2)))


def predict(torch, model, images: np.ndarray, batch: int = 32) -> np.ndarray:
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            out.append(model(to_tensor(torch, images[i : i + batch])).argmax(1).numpy().astype(np.uint8))
    model.train()
    return np.concatenate(out)


def export_onnx(torch, model, path: Path) -> None:
    """ONNX with dynamic height and width (any multiple of 16; the card's size is the nominal one)."""
    model.eval()
    dummy = torch.zeros(1, 3, INPUT_SIZE[1], INPUT_SIZE[0])
    axes = {"image": {2: "height", 3: "width"}, "logits": {2: "height", 3: "width"}}
    torch.onnx.export(
        model, dummy, str(path), input_names=["image"], output_names=["logits"], opset_version=17,
        dynamic_axes=axes, dynamo=False,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "segmentation_unet.onnx")
    ap.add_argument("--data", type=Path, default=ROOT / "data" / "seg-train")
    ap.add_argument("--farms", type=int, default=60)
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--val-farms", type=int, default=6)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument(
        "--minutes", type=float, default=12.0, help="training time budget (the schedule follows it)"
    )
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--crop", type=int, nargs=2, default=(160, 96), help="training crop (w h), x16")
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--width", type=int, default=16, help="channels of the first U-Net level")
    ap.add_argument("--seed", type=int, default=1000, help="seed of the first training farm")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--init", type=Path, default=None, help="warm start from a checkpoint (.pt) of this script"
    )
    args = ap.parse_args(argv)
    import torch

    from osiris_ros.perception.segmentation.unet import UNet, count_parameters

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    log = lambda m: print(m, flush=True)  # noqa: E731
    t0 = time.monotonic()
    if args.seed + args.farms > VAL_SEED0:
        ap.error(f"--seed + --farms must stay below the validation seeds ({VAL_SEED0})")
    train_x, train_y = load_or_render(
        args.data, list(range(args.seed, args.seed + args.farms)), args.views, log
    )
    val_x, val_y = load_or_render(
        args.data, list(range(VAL_SEED0, VAL_SEED0 + args.val_farms)), args.views, log
    )
    t_data = time.monotonic() - t0
    n_cls = len(CLASSES)
    weights = class_weights(train_y, n_cls)
    model = UNet(n_cls, args.width)
    history = []
    if args.init is not None:
        ckpt = torch.load(args.init, map_location="cpu")
        model.load_state_dict(ckpt["model"])
        history = ckpt.get("history", [])
        log(f"warm start from {args.init} ({sum(h['steps'] for h in history)} earlier steps)")
    log(f"{len(train_x)} training, {len(val_x)} validation images; {count_parameters(model)} parameters")
    opt = torch.optim.Adam(model.parameters(), lr=args.lr, weight_decay=1e-5)
    loss_fn = torch.nn.CrossEntropyLoss(weight=torch.from_numpy(weights))
    rng = np.random.default_rng(args.seed)
    t1 = time.monotonic()
    step, budget = 0, 60.0 * args.minutes
    while step < args.steps:
        progress = max(step / args.steps, (time.monotonic() - t1) / budget)
        if progress >= 1.0:
            break
        for group in opt.param_groups:  # linear warm-up over 5 %, then cosine decay
            group["lr"] = args.lr * min(1.0, progress / 0.05) * 0.5 * (1.0 + np.cos(np.pi * progress))
        idx = rng.choice(len(train_x), args.batch, replace=len(train_x) < args.batch)
        pairs = [random_crop(rng, augment(rng, train_x[i], train_y[i]), train_y[i], args.crop) for i in idx]
        xb = np.stack([p[0] for p in pairs])
        yb = np.stack([p[1] for p in pairs])
        loss = loss_fn(model(to_tensor(torch, xb)), torch.from_numpy(yb.astype(np.int64)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0:
            log(
                f"step {step} loss {loss.item():.4f} lr {opt.param_groups[0]['lr']:.2e} "
                f"({time.monotonic() - t1:.0f} s)"
            )
        step += 1
    t_train = time.monotonic() - t1
    history = [*history, {"steps": step, "seconds": round(t_train, 1), "lr": args.lr, "farms": args.farms}]
    torch.save({"model": model.state_dict(), "history": history}, args.data / "last.pt")
    pred = predict(torch, model, val_x)
    val = iou_table(confusion(pred, val_y, n_cls), [c.name for c in CLASSES])
    log("validation IoU: " + json.dumps(val))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(torch, model, args.out)
    sha = hashlib.sha256(args.out.read_bytes()).hexdigest()
    card = {
        "schema": "osiris_model_card/1",
        "model": args.out.name,
        "task": "semantic segmentation of row-crop farm images (osiris_ros.semantics class ids)",
        "architecture": f"U-Net, stride-2 stem + 4 levels, width {args.width}, "
        f"{count_parameters(model)} parameters",
        "input": {
            "name": "image",
            "shape": [1, 3, INPUT_SIZE[1], INPUT_SIZE[0]],
            "layout": "NCHW",
            "colour": "RGB",
            "range": [0.0, 1.0],
        },
        "output": {"name": "logits", "shape": [1, n_cls, INPUT_SIZE[1], INPUT_SIZE[0]]},
        "classes": [c.name for c in CLASSES],
        "sha256": sha,
        "bytes": args.out.stat().st_size,
        "licence": "Apache-2.0 (weights trained here from the Osiris generator's images only)",
        "training_data": {
            "generator": "osiris_ros.sim (procedural farms, open3d ray casting)",
            "farms": args.farms,
            "views_per_farm": args.views,
            "images": int(len(train_x)),
            "farm_seeds": [args.seed, args.seed + args.farms - 1],
            "randomised": "crop shapes/sizes, leaf and fruit colours, posts, path width, slope, sun "
            "azimuth/elevation/ambient (shadows), texture shapes, camera height/pitch/roll/yaw/focal; "
            "per batch: exposure, white balance, tone curve, saturation, per-class colour, blur, noise, "
            "JPEG, horizontal flips, random 1-1.5x windows",
        },
        "training": {
            "steps": step,
            "crop": list(args.crop),
            "batch": args.batch,
            "lr": args.lr,
            "loss": "class-weighted cross-entropy",
            "class_weights": [round(float(w), 3) for w in weights],
            "seconds_data": round(t_data, 1),
            "seconds_train": round(t_train, 1),
            "runs": history,
            "command": "scripts/train_segmentation.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
        },
        "validation": {
            "farms": args.val_farms,
            "farm_seeds": [VAL_SEED0, VAL_SEED0 + args.val_farms - 1],
            "images": int(len(val_x)),
            "iou": val,
        },
    }
    card_path = args.out.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    log(f"wrote {args.out} ({card['bytes']} bytes, sha256 {sha[:12]}…) and {card_path}")
    print(json.dumps({"iou": val, "seconds": round(time.monotonic() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
