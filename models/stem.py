"""Learned convolutional stems: the visual front end of every policy of the project.

`ConvStem` turns the current frame of each view into an 8 x 8 grid of feature tokens (the latent
tokenizer's grid, so token p of the stem and latent token p cover the same image region). It is
what lets a policy trained from scratch on ~100 demonstrations find a 4 cm cube at 64 px: a linear
embedding of fixed DCT coefficients followed by attention learned that too slowly to be useful
within the training budgets here (docs/models.md, "Why the policies were blind").

Per view: stride-2 3 x 3 convolutions (GroupNorm, GELU) down to the 8 x 8 grid, then a 1 x 1
projection to the token width. Each view has its own weights: a third-person image and a wrist
image share almost no statistics.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from models.config import GRID_ROWS, NUM_VIEWS


def conv_unit(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    groups = math.gcd(8, c_out)
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1),
        nn.GroupNorm(groups, c_out),
        nn.GELU(),
    )


class ViewEncoder(nn.Module):
    """One view: [B, 3, H, W] in [-1, 1] -> feature map [B, width, 8, 8] (H = W = 8 * 2^k)."""

    def __init__(self, width: int, image_side: int, channels: int) -> None:
        super().__init__()
        patch = image_side // GRID_ROWS
        if image_side % GRID_ROWS or patch & (patch - 1):
            raise ValueError(
                f"image_side: expected 8 x a power of two (64, 128, ...), got {image_side}"
            )
        downs = int(math.log2(patch))
        widths = [min(channels * 2**i, width) for i in range(max(downs, 1))]
        layers: list[nn.Module] = [conv_unit(3, widths[0], 2 if downs else 1)]
        for i in range(1, downs):
            layers.append(conv_unit(widths[i - 1], widths[i], 2))
        layers.append(conv_unit(widths[-1], width, 1))
        layers.append(nn.Conv2d(width, width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)


class ConvStem(nn.Module):
    """Both views -> tokens [B, 128, width] in the latent grid's order (row-major over the
    8 x 16 side-by-side grid: third-person in columns 0..7, wrist in 8..15)."""

    def __init__(self, width: int, image_side: int, channels: int = 16) -> None:
        super().__init__()
        self.image_side = image_side
        self.views = nn.ModuleList(
            ViewEncoder(width, image_side, channels) for _ in range(NUM_VIEWS)
        )

    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images: float [B, 2, H, W, 3] in [-1, 1] -> per view [B, width, 8, 8]."""
        if tuple(images.shape[2:4]) != (self.image_side, self.image_side):
            raise ValueError(
                f"images: the conv stem was built for {self.image_side} px (image_size), got "
                f"{tuple(images.shape[2:4])}"
            )
        x = images.permute(0, 1, 4, 2, 3)
        return [encoder(x[:, v]) for v, encoder in enumerate(self.views)]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        maps = torch.cat(self.feature_maps(images), dim=-1)  # [B, width, 8, 16]
        return maps.flatten(2).transpose(1, 2)
