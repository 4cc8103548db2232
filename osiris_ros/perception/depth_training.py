"""Training of the ``onnx`` depth backend's network (torch; the ``[train]`` extra only).

The network, :class:`PyDNetLite`, is a pyramidal encoder-decoder after PyDNet (Poggi, Aleotti, Tosi
& Mattoccia, "Towards real-time unsupervised monocular depth estimation on CPU", IROS 2018): a
5-level feature pyramid (stride-2 convolutions), and at each level from the coarsest a small
estimator that takes the level's features, the upsampled features and disparity of the coarser level
and outputs a disparity; the finest (1/2 resolution) is upsampled to the input size. It is monocular
at run time and outputs disparity as a share of the image width (sigmoid x ``max_disparity``).

It learns from rectified stereo pairs without labels (Godard, Mac Aodha & Brostow, "Unsupervised
monocular depth estimation with left-right consistency", CVPR 2017; Monodepth2, ICCV 2019):

* photometric reconstruction of the left image from the right one sampled at x - d (0.85 SSIM +
  0.15 L1), at every scale upsampled to the input resolution, with random left/right swap + mirror;
* edge-aware smoothness of the mean-normalised disparity;
* proxy supervision by the classical matcher on its confident pixels (our SGBM after its left-right,
  discontinuity and speckle checks; the "traditional stereo knowledge" of Tosi et al., CVPR 2019):
  L1 of log-disparity, so near and far pixels weigh alike;
* optionally, the same L1 against exact depth where a simulated run has it (``gt_weight``); a
  negative target is a bound ("farther than"), for exact depth beyond the working range.

The label terms are taken at every pyramid level upsampled to the input size (multi-scale
supervision, Monodepth2), the photometric and smoothness terms at the finest ``photo_scales``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

ENCODER_CHANNELS = (16, 32, 48, 64, 96)
ESTIMATOR_CHANNELS = (48, 32, 16)


def _conv(cin: int, cout: int, stride: int = 1, act: bool = True) -> nn.Module:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, 3, stride, 1)]
    if act:
        layers.append(nn.LeakyReLU(0.2, inplace=True))
    return nn.Sequential(*layers)


class PyDNetLite(nn.Module):
    """Image (N,3,H,W) RGB in [0,1], H and W multiples of 32 -> disparity share of width (N,1,H,W)."""

    def __init__(self, max_disparity: float = 0.15, encoder: tuple[int, ...] = ENCODER_CHANNELS,
                 estimator: tuple[int, ...] = ESTIMATOR_CHANNELS) -> None:
        super().__init__()
        self.max_disparity = max_disparity
        chans = (3, *encoder)
        self.encoder = nn.ModuleList(
            nn.Sequential(_conv(chans[i], chans[i + 1], 2), _conv(chans[i + 1], chans[i + 1]))
            for i in range(len(encoder)))
        self.estimators = nn.ModuleList()
        for level, c in enumerate(encoder):
            cin = c + (0 if level == len(encoder) - 1 else 8 + 1)
            layers, prev = [], cin
            for width in estimator:
                layers.append(_conv(prev, width))
                prev = width
            layers.append(_conv(prev, 8))
            self.estimators.append(nn.Sequential(*layers))
        self.heads = nn.ModuleList(nn.Conv2d(8, 1, 3, 1, 1) for _ in encoder)

    def forward_pyramid(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Disparities (share of width) from the finest (1/2) to the coarsest (1/32) level."""
        feats, x = [], image
        for block in self.encoder:
            x = block(x)
            feats.append(x)
        disps: list[torch.Tensor] = []
        up_feat = up_disp = None
        for level in reversed(range(len(feats))):
            x = feats[level]
            if up_feat is not None:
                x = torch.cat([x, up_feat, up_disp], 1)
            f = self.estimators[level](x)
            d = self.max_disparity * torch.sigmoid(self.heads[level](f))
            disps.insert(0, d)
            if level:
                up_feat = F.interpolate(f, scale_factor=2.0, mode="bilinear", align_corners=False)
                up_disp = F.interpolate(d, scale_factor=2.0, mode="bilinear", align_corners=False)
        return disps

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return F.interpolate(self.forward_pyramid(image)[0], size=image.shape[-2:], mode="bilinear",
                             align_corners=False)


def load_onnx_weights(model: PyDNetLite, path: str) -> None:
    """Warm start: ``model``'s parameters from an ONNX export of the same architecture (the initializers
    keep the parameter names); a missing or misshapen parameter is an error."""
    import onnx
    from onnx import numpy_helper

    weights = {i.name: numpy_helper.to_array(i) for i in onnx.load(path).graph.initializer}
    state = model.state_dict()
    missing = [k for k, v in state.items() if k not in weights or weights[k].shape != tuple(v.shape)]
    if missing:
        raise ValueError(f"{path}: not an export of this network (no {missing[0]} of shape "
                         f"{tuple(state[missing[0]].shape)})")
    model.load_state_dict({k: torch.from_numpy(weights[k].copy()) for k in state})


def warp_from_right(right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """The left view synthesised from the right image: I_R(x - d * W) (bilinear, border padding)."""
    n, _, h, w = right.shape
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
    grid_x = xs.expand(n, h, w) - 2.0 * disparity[:, 0] * (w - 1) / w  # share of width -> [-1,1] units
    grid = torch.stack([grid_x, ys.expand(n, h, w)], dim=-1)
    return F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2 on 3x3 windows (Monodepth's photometric term)."""
    c1, c2 = 0.01**2, 0.03**2
    mx, my = F.avg_pool2d(x, 3, 1, 1), F.avg_pool2d(y, 3, 1, 1)
    sx = F.avg_pool2d(x * x, 3, 1, 1) - mx * mx
    sy = F.avg_pool2d(y * y, 3, 1, 1) - my * my
    sxy = F.avg_pool2d(x * y, 3, 1, 1) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sx + sy + c2))
    return torch.clamp((1 - s) / 2, 0, 1)


def smoothness(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware first-order smoothness of the mean-normalised disparity (Monodepth2)."""
    d = disparity / (disparity.mean(dim=(2, 3), keepdim=True) + 1e-7)
    dx, dy = (d[..., :, 1:] - d[..., :, :-1]).abs(), (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def log_l1(disparity: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean |log d - log d*| over the pixels where the target is known (> 0); a negative target -t is
    a bound (the pixel is farther than disparity t: only log d - log t > 0 costs); 0 if none is known."""
    known, bound = target > 0, target < 0
    if not bool(known.any() or bound.any()):
        return disparity.sum() * 0.0
    log_d = torch.log(disparity + 1e-6)
    cost = (log_d[known] - torch.log(target[known])).abs().sum()
    cost = cost + torch.relu(log_d[bound] - torch.log(-target[bound])).sum()
    return cost / (known.sum() + bound.sum())


@dataclass(frozen=True)
class LossWeights:
    photometric: float = 1.0
    smoothness: float = 1e-3
    proxy: float = 1.0
    ground_truth: float = 0.0


def depth_loss(model: PyDNetLite, left: torch.Tensor, right: torch.Tensor, proxy: torch.Tensor,
               truth: torch.Tensor | None, weights: LossWeights, scales: int = 4,
               photo_scales: int | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss of a batch (images RGB [0,1], targets as disparity shares, 0 = unknown) and its
    terms: the label terms (proxy, ground truth) over the ``scales`` finest pyramid levels, each
    upsampled to the input size (multi-scale supervision, Monodepth2), the photometric and smoothness
    terms over the ``photo_scales`` finest (default ``scales``); each term is the mean over its levels."""
    photo_scales = scales if photo_scales is None else photo_scales
    size = left.shape[-2:]
    photo = smooth = sup = gt = left.new_zeros(())
    pyramid = model.forward_pyramid(left)
    for scale, d in enumerate(pyramid[:max(scales, photo_scales)]):
        d_full = F.interpolate(d, size=size, mode="bilinear", align_corners=False)
        if scale < photo_scales and weights.photometric > 0:
            synth = warp_from_right(right, d_full)
            photo = photo + (0.85 * ssim(synth, left).mean(1) + 0.15 * (synth - left).abs().mean(1)).mean()
            small = F.interpolate(left, size=d.shape[-2:], mode="area")
            smooth = smooth + smoothness(d, small) / 2**scale
        if scale < scales:
            if weights.proxy > 0:
                sup = sup + log_l1(d_full, proxy)
            if truth is not None and weights.ground_truth > 0:
                gt = gt + log_l1(d_full, truth)
    photo, smooth = photo / max(photo_scales, 1), smooth / max(photo_scales, 1)
    sup, gt = sup / scales, gt / scales
    total = (weights.photometric * photo + weights.smoothness * smooth + weights.proxy * sup
             + weights.ground_truth * gt)
    terms = {k: float(v.detach()) for k, v in
             (("photometric", photo), ("smoothness", smooth), ("proxy", sup), ("ground_truth", gt))}
    return total, terms
