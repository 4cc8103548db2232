"""The learned segmenter's network: a small U-Net (Ronneberger et al., MICCAI 2015), ~0.5 M parameters.

Training only (torch, the ``[train]`` extra); the product runs its ONNX export with onnxruntime
(``learned.py``). Input: (N, 3, H, W) float32 RGB in [0, 1] with H, W multiples of 16; output:
(N, C, H, W) class logits. A stride-2 stem convolution, then four levels (16-32-64-128 channels,
three 2x downsamplings), two 3x3 conv + BN + ReLU per level, bilinear upsampling and skip
concatenation in the decoder, the logits upsampled 2x to the input: the levels run on a quarter of
the pixels, which makes training and inference 4x cheaper on a CPU at the same parameter count.
"""

from __future__ import annotations

import torch
from torch import nn


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    def __init__(self, classes: int, width: int = 16) -> None:
        super().__init__()
        c = [width, 2 * width, 4 * width, 8 * width]
        self.stem = nn.Sequential(
            nn.Conv2d(3, c[0], 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(c[0]),
            nn.ReLU(inplace=True),
        )
        self.enc = nn.ModuleList(
            [_block(c[0], c[0]), _block(c[0], c[1]), _block(c[1], c[2]), _block(c[2], c[3])]
        )
        self.dec = nn.ModuleList(
            [_block(c[3] + c[2], c[2]), _block(c[2] + c[1], c[1]), _block(c[1] + c[0], c[0])]
        )
        self.head = nn.Conv2d(c[0], classes, 1)
        self.pool = nn.MaxPool2d(2)
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        x = self.stem(x)
        for i, enc in enumerate(self.enc):
            x = enc(x if i == 0 else self.pool(x))
            skips.append(x)
        for dec, skip in zip(self.dec, reversed(skips[:-1]), strict=True):
            x = dec(torch.cat([self.up(x), skip], dim=1))
        return self.up(self.head(x))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
