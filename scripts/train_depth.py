#!/usr/bin/env python3
"""Train the ``onnx`` depth backend's network from rectified stereo pairs of any bag; export ONNX + card.

No labels needed: the network (``perception/depth_training.py``, PyDNet-like, monocular at run time)
learns by reconstructing the left image from the right one, with edge-aware smoothness and the
confident pixels of our SGBM (left-right, discontinuity and speckle checked) as proxy labels, so a user
can train on a bag of their own farm. ``--gt-weight`` > 0 adds exact depth where a simulated run has
it (``farm`` beside the bag). ``--random-farms N`` adds stereo pairs of N domain-randomised generator
farms with their exact depth, no bag needed (``perception/depth_data.random_farm_pairs``: the
segmentation's random farms, textures, camera poses and camera photometry). ``--val-bag`` (simulated
runs the training did not see) gives the validation figures written to the model card; the card
``<out>.json`` also holds the sha256 that depth_node checks at load, the input size, the output kind
and the training data.

    nice -n 10 scripts/train_depth.py --bag data/depth-train-demo21/bag data/depth-train-vine5/bag \\
        --val-bag data/demo/bag --minutes 12 --out models/depth_pydnet.onnx
    nice -n 10 scripts/train_depth.py --random-farms 48 --gt-weight 1 --proxy-weight 0 --photo-weight 0 \\
        --cache data/depth-random --minutes 12 --out /tmp/depth.onnx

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

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402, N812

from osiris_ros.eval.depth import evaluate_depth  # noqa: E402
from osiris_ros.odometry.offline import BagTopics, read_camera  # noqa: E402
from osiris_ros.perception.depth_data import (  # noqa: E402
    IMAGE_KEYS,
    bag_stereo_keyframes,
    random_farm_pairs,
    render_truth,
    rgb,
    share_map,
    stack_pairs,
    training_camera,
)
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig  # noqa: E402
from osiris_ros.perception.depth_training import (  # noqa: E402
    LossWeights,
    PyDNetLite,
    depth_loss,
    load_onnx_weights,
)
from osiris_ros.perception.onnx_model import sha256_of  # noqa: E402
from osiris_ros.perception.stereo_depth import StereoDepth  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402

LICENCE = "Apache-2.0 (the repository LICENSE); weights trained here on synthetic Osiris farm runs only"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", nargs="*", default=[], help="bag directories with rectified stereo")
    p.add_argument("--random-farms", type=int, default=0,
                   help="domain-randomised generator farms to render pairs of (exact depth, no bag)")
    p.add_argument("--farm-views", type=int, default=16, help="stereo pairs per random farm")
    p.add_argument("--farm-seed", type=int, default=2000, help="seed of the first random farm")
    p.add_argument("--out", default=str(ROOT / "models" / "depth_pydnet.onnx"))
    p.add_argument("--input-size", type=int, nargs=2, default=(320, 192), metavar=("W", "H"),
                   help="network input (multiples of 32)")
    p.add_argument("--train-scale", type=int, default=1, choices=(1, 2, 4),
                   help="train and export the net at --input-size / this factor (pairs prepared, and "
                        "cached, at --input-size are shrunk)")
    p.add_argument("--every-m", type=float, default=0.2, help="m between training pairs (bags with truth)")
    p.add_argument("--stride", type=int, default=3, help="every n-th pair (bags without truth)")
    p.add_argument("--max-pairs", type=int, default=400, help="training pairs at most, over all bags")
    p.add_argument("--cache", help="folder for the prepared pairs of each bag (reused when present)")
    p.add_argument("--minutes", type=float, default=12.0, help="training time budget of this run")
    p.add_argument("--steps", type=int, default=0, help="stop at this many steps in all (0 = time budget)")
    p.add_argument("--total-steps", type=int, default=0,
                   help="length of the cosine schedule over resumed runs (0: this run's budget)")
    p.add_argument("--checkpoint", help="torch checkpoint written every --save-every steps and at the end")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint when it exists")
    p.add_argument("--init", help="warm start from an ONNX export of this script (not when resuming)")
    p.add_argument("--save-every", type=int, default=50)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--scales", type=int, default=4, choices=(1, 2, 3, 4, 5),
                   help="pyramid levels with the label (proxy, ground-truth) losses")
    p.add_argument("--photo-scales", type=int, default=2, choices=(0, 1, 2, 3, 4, 5),
                   help="pyramid levels with the photometric and smoothness losses")
    p.add_argument("--photo-weight", type=float, default=1.0, help="weight of the photometric loss")
    p.add_argument("--gt-weight", type=float, default=0.0, help="weight of exact depth (simulated runs)")
    p.add_argument("--far-m", type=float, default=20.0,
                   help="m; exact depth beyond it only says 'farther' (a bound, not a value), 0 = off")
    p.add_argument("--proxy-weight", type=float, default=1.0, help="weight of the SGBM proxy labels")
    p.add_argument("--val-bag", nargs="*", default=[],
                   help="simulated runs for the validation figures (farm beside each)")
    p.add_argument("--val-every-m", type=float, nargs="*", default=[1.0],
                   help="m between validation keyframes: one for all --val-bag or one per bag")
    p.add_argument("--val-limit", type=int, default=30)
    p.add_argument("--val-fit", default="", help="fit of the validation (default: the card's, none)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (more oversubscribe a busy CPU)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not args.bag and not args.random_farms:
        p.error("give --bag and/or --random-farms")
    if len(args.val_every_m) not in (1, len(args.val_bag)):
        p.error("--val-every-m: one value, or one per --val-bag")
    return args


def bag_pairs(bag: str, args: argparse.Namespace, limit: int) -> dict[str, np.ndarray]:
    """One bag's training pairs at the input size: images (uint8), SGBM proxy of the left view and,
    with ``--gt-weight``, the exact disparity of both views (float16 shares, 0 = unknown)."""
    size = tuple(args.input_size)
    camera, frames = bag_stereo_keyframes(bag, every_m=args.every_m, stride=args.stride, limit=limit)
    stereo = StereoDepth(camera.fx, camera.baseline, doffs=camera.doffs)
    farm = Path(bag).resolve().parent / "farm"
    out: dict[str, list] = {"left": [], "right": [], "proxy": [], "truth": [], "truth_right": []}
    for k in frames:
        out["left"].append(rgb(k.left, size))
        out["right"].append(rgb(k.right, size))
        out["proxy"].append(share_map(stereo.compute(k.left, k.right).disparity, size))
        if args.gt_weight > 0:
            if k.T_odom_base is None or not farm.is_dir():
                raise SystemExit(f"--gt-weight needs simulated runs: {bag} has no truth / farm")
            for key, view in (("truth", "left"), ("truth_right", "right")):
                z, _ = render_truth(farm, camera, k, view)
                with np.errstate(divide="ignore", invalid="ignore"):
                    out[key].append(share_map(camera.fx * camera.baseline / z - camera.doffs, size))
    return stack_pairs(out)


def bound_far(truth: np.ndarray, far_share: float) -> np.ndarray:
    """Exact disparity shares beyond the working range (0 < share < ``far_share``) -> the bound
    -far_share: the net only has to know they are far (``depth_training.log_l1``)."""
    return np.where((truth > 0) & (truth < far_share), np.float16(-far_share), truth).astype(truth.dtype)


def far_bound(part: dict[str, np.ndarray], fx: float, baseline: float, doffs: float, width: int,
              far_m: float) -> dict[str, np.ndarray]:
    """``part`` with its exact disparities beyond ``far_m`` (camera fx, baseline, doffs, width) bounded."""
    if far_m <= 0:
        return part
    far_share = np.float16((fx * baseline / far_m - doffs) / width)
    return {k: bound_far(v, far_share) if k.startswith("truth") else v for k, v in part.items()}


def cached(path: Path | None, make) -> dict[str, np.ndarray]:
    """``make()``, kept in ``path`` (an .npz; reused when present; None = not kept)."""
    if path is not None and path.is_file():
        return dict(np.load(path))
    part = make()
    if path is not None and part:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **part)
        tmp.replace(path)
    return part


def load_pairs(args: argparse.Namespace) -> dict[str, np.ndarray]:
    """The training pairs of the bags (at most --max-pairs over all) and of the random farms."""
    cache = Path(args.cache) if args.cache else None
    w, h = args.input_size
    parts = []
    per_bag = max(args.max_pairs // max(len(args.bag), 1), 1)
    for bag in args.bag:
        name = "_".join(Path(bag).resolve().parts[-2:])
        path = cache / f"{name}_{w}x{h}_e{args.every_m}_s{args.stride}_n{per_bag}" \
                       f"{'_gt' if args.gt_weight > 0 else ''}.npz" if cache else None
        part = cached(path, lambda bag=bag: bag_pairs(bag, args, per_bag))
        print(f"{bag}: {len(part.get('left', ()))} stereo pairs", flush=True)
        with BagSource(Path(bag)) as source:
            camera = read_camera(source, BagTopics())
        parts.append(far_bound(part, camera.fx, camera.baseline, camera.doffs, camera.width, args.far_m))
    camera = training_camera((w, h))
    for seed in range(args.farm_seed, args.farm_seed + args.random_farms):
        path = cache / f"farm{seed}_v{args.farm_views}_{w}x{h}.npz" if cache else None
        part = cached(path, lambda seed=seed: random_farm_pairs(seed, args.farm_views, (w, h)))
        parts.append(far_bound(part, camera.fx, camera.baseline, 0.0, camera.width, args.far_m))
    if args.random_farms:
        print(f"{args.random_farms} random farms: {sum(len(p['left']) for p in parts[len(args.bag):])} "
              "stereo pairs", flush=True)
    parts = [p for p in parts if p]
    if not parts:
        raise SystemExit("no stereo pairs in the bags or random farms")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def augment(left: torch.Tensor, right: torch.Tensor, proxy: torch.Tensor, truth: torch.Tensor | None,
            truth_right: torch.Tensor | None, gen: torch.Generator) -> tuple:
    """Random left/right swap + mirror (the left targets then become the right view's: the proxy is
    unknown, the exact disparity is the right view's) and the same photometric jitter on both views
    (gain per channel, gamma, brightness). Images uint8 -> float [0, 1]; targets float16 -> float."""
    left, right = left.float() / 255.0, right.float() / 255.0
    proxy = proxy.float()
    truth = truth.float() if truth is not None else None
    n = left.shape[0]
    swap = torch.rand(n, generator=gen) < 0.5
    if swap.any():
        l2, r2 = right[swap].flip(-1), left[swap].flip(-1)
        left[swap], right[swap] = l2, r2
        proxy[swap] = 0
        if truth is not None:
            truth[swap] = truth_right[swap].float().flip(-1) if truth_right is not None else 0
    gain = 0.8 + 0.4 * torch.rand(n, 3, 1, 1, generator=gen)
    gamma = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    bright = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    jitter = lambda x: torch.clamp((x ** gamma) * gain * bright, 0, 1)  # noqa: E731
    return jitter(left), jitter(right), proxy, truth


def shrink(data: dict[str, torch.Tensor], factor: int) -> dict[str, torch.Tensor]:
    """Pairs at 1/``factor`` size: images area-averaged, targets every ``factor``-th pixel (a disparity
    share is a share of the width, so it does not change with the size)."""
    out = {}
    for key, value in data.items():
        if key in IMAGE_KEYS:
            out[key] = F.avg_pool2d(value.float(), factor).round().to(torch.uint8)
        else:
            out[key] = value[..., ::factor, ::factor].contiguous()
    return out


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


def validate(path: Path, bag: str, every_m: float, limit: int, fit: str = "") -> dict:
    camera, frames = bag_stereo_keyframes(bag, every_m=every_m, limit=limit)
    farm = Path(bag).resolve().parent / "farm"
    net = OnnxDepth(camera, OnnxDepthConfig(model=str(path), fit=fit))
    keyframes = list(frames)
    truths = [render_truth(farm, camera, k) for k in keyframes]
    return evaluate_depth(lambda k: net.depth(k.left, k.right), keyframes, truths)


def random_farms_entry(args: argparse.Namespace) -> dict:
    """The card's account of the random farms (none: empty)."""
    if not args.random_farms:
        return {}
    return {"random_farms": {
        "seeds": [args.farm_seed, args.farm_seed + args.random_farms - 1], "pairs_per_farm": args.farm_views,
        "generator": "perception/depth_data.random_farm_pairs: segmentation/training_data's random farms, "
                     "texture shapes and camera poses, ZED 2i VGA rendered at the input size, one random "
                     "camera photometry per pair (per-class colour, exposure, white balance, tone, "
                     "saturation, blur, noise per view, JPEG), exact disparity of both views"}}


def save_checkpoint(path: Path, model: PyDNetLite, opt: torch.optim.Optimizer, gen: torch.Generator,
                    state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(), **state}, tmp)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    size = (args.input_size[0] // args.train_scale, args.input_size[1] // args.train_scale)
    if size[0] % 32 or size[1] % 32:
        raise SystemExit(f"--input-size {tuple(args.input_size)} / --train-scale {args.train_scale}: "
                         "W and H must be multiples of 32")
    if args.resume and not args.checkpoint:
        raise SystemExit("--resume needs --checkpoint PATH")
    t0 = time.monotonic()
    data = {k: torch.from_numpy(v) for k, v in load_pairs(args).items()}
    if args.train_scale > 1:
        data = shrink(data, args.train_scale)
    n = len(data["left"])
    model = PyDNetLite()
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    weights = LossWeights(photometric=args.photo_weight, proxy=args.proxy_weight,
                          ground_truth=args.gt_weight)
    gen = torch.Generator().manual_seed(args.seed)
    state = {"step": 0, "minutes": 0.0}
    checkpoint = Path(args.checkpoint) if args.checkpoint else None
    if args.resume and checkpoint.is_file():
        saved = torch.load(checkpoint, weights_only=False)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["opt"])
        gen.set_state(saved["gen"])
        state = {"step": saved["step"], "minutes": saved["minutes"]}
        print(f"resumed {checkpoint} at step {state['step']} ({state['minutes']:.1f} min)", flush=True)
    elif args.init:
        load_onnx_weights(model, args.init)
        print(f"warm start from {args.init}", flush=True)
    budget = args.minutes * 60.0
    t_train, step, terms = time.monotonic(), state["step"], {}
    first = step

    def progress(elapsed: float) -> float:
        if args.total_steps:
            return step / args.total_steps
        return (step - first) / args.steps if args.steps else elapsed / max(budget, 1e-9)

    def keep() -> None:
        if checkpoint is not None:
            save_checkpoint(checkpoint, model, opt, gen, {
                "step": step, "minutes": state["minutes"] + (time.monotonic() - t_train) / 60})

    model.train()
    while True:
        elapsed = time.monotonic() - t_train
        if (args.steps and step >= args.steps) or (not args.steps and elapsed >= budget):
            break
        for group in opt.param_groups:  # cosine decay over the schedule
            group["lr"] = args.lr * 0.5 * (1 + np.cos(np.pi * min(progress(elapsed), 1.0)))
        idx = torch.randint(0, n, (min(args.batch, n),), generator=gen)
        batch = augment(data["left"][idx], data["right"][idx], data["proxy"][idx],
                        data["truth"][idx] if "truth" in data else None,
                        data["truth_right"][idx] if "truth_right" in data else None, gen)
        loss, terms = depth_loss(model, *batch, weights, args.scales, args.photo_scales)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 20 == 0 or step == first + 1:
            print(f"step {step} ({elapsed:.0f} s): loss {float(loss.detach()):.4f} "
                  + " ".join(f"{k} {v:.4f}" for k, v in terms.items()), flush=True)
        if step % args.save_every == 0:
            keep()
    if step > first:
        keep()
    minutes = state["minutes"] + (time.monotonic() - t_train) / 60
    out = Path(args.out)
    export(model, out, size)
    card = {
        "model": out.name, "sha256": sha256_of(out),
        "architecture": "PyDNetLite (osiris_ros/perception/depth_training.py)",
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "input": "float32 [1, 3, H, W] RGB in [0, 1]", "input_size": list(size),
        "output": "disparity_share", "fit": args.val_fit or "auto",
        "training": {"bags": [str(b) for b in args.bag], **random_farms_entry(args),
                     **({"init": f"{args.init} (sha256 {sha256_of(Path(args.init))})"} if args.init else {}),
                     "pairs": n,
                     "steps": step, "batch": args.batch,
                     "minutes": round(minutes, 1), "lr": args.lr,
                     "losses": f"{args.photo_weight} photometric (0.85 SSIM + 0.15 L1, {args.photo_scales} "
                               f"scales) + 1e-3 edge-aware smoothness + {args.proxy_weight} SGBM proxy "
                               "log-L1 + "
                               f"{args.gt_weight} exact-depth log-L1 ({args.scales} scales; "
                               f"beyond {args.far_m} m a bound only)",
                     "final_terms": {k: round(v, 5) for k, v in terms.items()}},
        "licence": LICENCE,
    }
    card_path = out.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")  # the new sha256 before validation loads it
    every = args.val_every_m * len(args.val_bag) if len(args.val_every_m) == 1 else args.val_every_m
    if args.val_bag:
        card["validation"] = [{"bag": bag, "every_m": m, "fit": args.val_fit or "auto",
                               **validate(out, bag, m, args.val_limit, args.val_fit)}
                              for bag, m in zip(args.val_bag, every, strict=True)]
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    summary = {"model": str(out), "steps": step, "pairs": n, "seconds": round(time.monotonic() - t0, 1),
               "validation": card.get("validation")}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
