#!/usr/bin/env python3
"""Train the ``onnx`` depth backend's network from rectified stereo pairs of any bag; export ONNX + card.

No labels needed: the network (``perception/depth_training.py``, PyDNet-like, monocular at run time)
learns by reconstructing the left image from the right one, with edge-aware smoothness and the
confident pixels of our SGBM (left-right, discontinuity and speckle checked) as proxy labels, so a user
can train on a bag of their own farm. ``--gt-weight`` > 0 adds exact depth where a simulated run has
it (``farm`` beside the bag). ``--val-bag`` (a simulated run the training did not see) gives the
validation figures written to the model card; the card ``<out>.json`` also holds the sha256 that
depth_node checks at load, the input size, the output kind and the training data.

    nice -n 10 scripts/train_depth.py --bag data/depth-train-demo21/bag data/depth-train-vine5/bag \\
        --val-bag data/demo/bag --minutes 12 --out models/depth_pydnet.onnx

Needs the ``[train]`` extra (requirements-train.txt: torch, onnx). Last line: JSON summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from osiris_ros.eval.depth import evaluate_depth  # noqa: E402
from osiris_ros.perception.depth_data import bag_stereo_keyframes, render_truth  # noqa: E402
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig  # noqa: E402
from osiris_ros.perception.depth_training import LossWeights, PyDNetLite, depth_loss  # noqa: E402
from osiris_ros.perception.onnx_model import sha256_of  # noqa: E402
from osiris_ros.perception.stereo_depth import StereoDepth  # noqa: E402

LICENCE = "Apache-2.0 (the repository LICENSE); weights trained here on synthetic Osiris farm runs only"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", nargs="+", required=True, help="bag directories with rectified stereo")
    p.add_argument("--out", default=str(ROOT / "models" / "depth_pydnet.onnx"))
    p.add_argument("--input-size", type=int, nargs=2, default=(224, 128), metavar=("W", "H"),
                   help="network input (multiples of 32)")
    p.add_argument("--every-m", type=float, default=0.2, help="m between training pairs (bags with truth)")
    p.add_argument("--stride", type=int, default=3, help="every n-th pair (bags without truth)")
    p.add_argument("--max-pairs", type=int, default=400, help="training pairs at most, over all bags")
    p.add_argument("--minutes", type=float, default=12.0, help="training time budget")
    p.add_argument("--steps", type=int, default=0, help="stop after this many steps (0 = time budget)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--scales", type=int, default=2, choices=(1, 2, 3, 4), help="pyramid levels with losses")
    p.add_argument("--gt-weight", type=float, default=0.0, help="weight of exact depth (simulated runs)")
    p.add_argument("--proxy-weight", type=float, default=1.0, help="weight of the SGBM proxy labels")
    p.add_argument("--val-bag", help="simulated run for the validation figures (farm beside it)")
    p.add_argument("--val-limit", type=int, default=30)
    p.add_argument("--threads", type=int, default=1, help="torch threads (more oversubscribe a busy CPU)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """BGR/BGRA/grey uint8 -> RGB float32 (3,H,W) in [0,1] at ``size`` (W, H)."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)[:, :, ::-1]
    return np.ascontiguousarray(small.transpose(2, 0, 1), np.float32) / 255.0


def share_map(disparity_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Disparity [px] at full width (NaN = unknown) -> disparity share of width at ``size``, 0 = unknown."""
    share = np.nan_to_num(disparity_px / disparity_px.shape[1], nan=0.0).astype(np.float32)
    return cv2.resize(share, size, interpolation=cv2.INTER_NEAREST)[None]


def load_pairs(args: argparse.Namespace) -> dict[str, np.ndarray]:
    size = tuple(args.input_size)
    lefts, rights, proxies, truths = [], [], [], []
    per_bag = max(args.max_pairs // len(args.bag), 1)
    for bag in args.bag:
        camera, frames = bag_stereo_keyframes(bag, every_m=args.every_m, stride=args.stride, limit=per_bag)
        stereo = StereoDepth(camera.fx, camera.baseline, doffs=camera.doffs)
        farm = Path(bag).resolve().parent / "farm"
        n = 0
        for k in frames:
            lefts.append(rgb(k.left, size))
            rights.append(rgb(k.right, size))
            proxies.append(share_map(stereo.compute(k.left, k.right).disparity, size))
            if args.gt_weight > 0:
                if k.T_odom_base is None or not farm.is_dir():
                    raise SystemExit(f"--gt-weight needs simulated runs: {bag} has no truth / farm")
                z, _ = render_truth(farm, camera, k)
                with np.errstate(divide="ignore", invalid="ignore"):
                    truths.append(share_map(camera.fx * camera.baseline / z - camera.doffs, size))
            n += 1
        print(f"{bag}: {n} stereo pairs", flush=True)
    if not lefts:
        raise SystemExit("no stereo pairs in the bags")
    out = {"left": np.stack(lefts), "right": np.stack(rights), "proxy": np.stack(proxies)}
    if truths:
        out["truth"] = np.stack(truths)
    return out


def augment(left: torch.Tensor, right: torch.Tensor, proxy: torch.Tensor, truth: torch.Tensor | None,
            gen: torch.Generator) -> tuple:
    """Random left/right swap + mirror (the targets belong to the left view: unknown after a swap) and
    the same photometric jitter on both views (gain per channel, gamma, brightness)."""
    n = left.shape[0]
    swap = torch.rand(n, generator=gen) < 0.5
    if swap.any():
        l2, r2 = right[swap].flip(-1), left[swap].flip(-1)
        left, right = left.clone(), right.clone()
        left[swap], right[swap] = l2, r2
        proxy = proxy.clone()
        proxy[swap] = 0
        if truth is not None:
            truth = truth.clone()
            truth[swap] = 0
    gain = 0.8 + 0.4 * torch.rand(n, 3, 1, 1, generator=gen)
    gamma = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    bright = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    jitter = lambda x: torch.clamp((x ** gamma) * gain * bright, 0, 1)  # noqa: E731
    return jitter(left), jitter(right), proxy, truth


def export(model: PyDNetLite, path: Path, size: tuple[int, int]) -> None:
    import onnx

    model.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, size[1], size[0])
    torch.onnx.export(model, (dummy,), str(path), input_names=["image"], output_names=["disparity_share"],
                      opset_version=17, dynamo=False)
    proto = onnx.load(str(path))
    for key, value in (("osiris_output", "disparity_share"), ("osiris_input_size", f"{size[0]},{size[1]}"),
                       ("osiris_model", "PyDNetLite (scripts/train_depth.py)")):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(path))


def validate(path: Path, bag: str, limit: int) -> dict:
    camera, frames = bag_stereo_keyframes(bag, every_m=1.0, limit=limit)
    farm = Path(bag).resolve().parent / "farm"
    net = OnnxDepth(camera, OnnxDepthConfig(model=str(path)))
    keyframes = list(frames)
    truths = [render_truth(farm, camera, k) for k in keyframes]
    return evaluate_depth(lambda k: net.depth(k.left, k.right), keyframes, truths)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    size = tuple(args.input_size)
    if size[0] % 32 or size[1] % 32:
        raise SystemExit(f"--input-size {size}: W and H must be multiples of 32")
    t0 = time.monotonic()
    data = {k: torch.from_numpy(v) for k, v in load_pairs(args).items()}
    n = len(data["left"])
    model = PyDNetLite()
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    weights = LossWeights(proxy=args.proxy_weight, ground_truth=args.gt_weight)
    gen = torch.Generator().manual_seed(args.seed)
    budget = args.minutes * 60.0
    t_train, step, terms = time.monotonic(), 0, {}
    model.train()
    while True:
        elapsed = time.monotonic() - t_train
        if (args.steps and step >= args.steps) or (not args.steps and elapsed >= budget):
            break
        progress = step / args.steps if args.steps else elapsed / budget
        for group in opt.param_groups:  # cosine decay over the budget
            group["lr"] = args.lr * 0.5 * (1 + np.cos(np.pi * min(progress, 1.0)))
        idx = torch.randint(0, n, (min(args.batch, n),), generator=gen)
        batch = augment(data["left"][idx], data["right"][idx], data["proxy"][idx],
                        data["truth"][idx] if "truth" in data else None, gen)
        loss, terms = depth_loss(model, *batch, weights, args.scales)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 20 == 0 or step == 1:
            print(f"step {step} ({elapsed:.0f} s): loss {float(loss.detach()):.4f} "
                  + " ".join(f"{k} {v:.4f}" for k, v in terms.items()), flush=True)
    out = Path(args.out)
    export(model, out, size)
    card = {
        "model": out.name, "sha256": sha256_of(out),
        "architecture": "PyDNetLite (osiris_ros/perception/depth_training.py)",
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "input": "float32 [1, 3, H, W] RGB in [0, 1]", "input_size": list(size),
        "output": "disparity_share", "fit": "auto",
        "training": {"bags": [str(b) for b in args.bag], "pairs": n, "steps": step, "batch": args.batch,
                     "minutes": round((time.monotonic() - t_train) / 60, 1), "lr": args.lr,
                     "losses": f"photometric (0.85 SSIM + 0.15 L1, {args.scales} scales) + 1e-3 edge-aware "
                               "smoothness + "
                               f"{args.proxy_weight} SGBM proxy log-L1 + {args.gt_weight} exact-depth log-L1",
                     "final_terms": {k: round(v, 5) for k, v in terms.items()}},
        "licence": LICENCE,
    }
    if args.val_bag:
        card["validation"] = {"bag": args.val_bag, **validate(out, args.val_bag, args.val_limit)}
    out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    summary = {"model": str(out), "steps": step, "pairs": n, "seconds": round(time.monotonic() - t0, 1),
               "validation": card.get("validation")}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
