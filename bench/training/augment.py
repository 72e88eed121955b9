"""Training-time image augmentation (the recipe, not the model: evaluation never applies it).

`random_shift` is DrQ's random shift: each view of each window is translated by up to `pad`
pixels in x and y, borders repeating the edge pixels (replicate-pad then crop). One shift per
(window, view), shared by all nine frames s0..s8 of the window, so the video objective still sees
one consistent camera over time. With ~100 demonstrations it is what keeps a pixel policy from
memorising the exact pixel position of each training scene.
"""

from __future__ import annotations

import torch


def random_shift(frames: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """frames: uint8 [B, T, V, H, W, C] -> the same shape, each (window, view) shifted.

    A loop over (window, view) of two index gathers: on one CPU thread it measured faster than
    one batched advanced-indexing gather (20 vs 41 ms for 16 windows of 9 x 2 frames at 64 px)
    and than replicate-padding then cropping (28 ms)."""
    if pad <= 0:
        return frames
    b, _, views, h, w, _ = frames.shape
    shifts = torch.randint(-pad, pad + 1, (b, views, 2), generator=generator)
    out = torch.empty_like(frames)
    rows, cols = torch.arange(h), torch.arange(w)
    for i in range(b):
        for v in range(views):
            dy, dx = (int(s) for s in shifts[i, v])
            r = (rows + dy).clamp(0, h - 1)
            c = (cols + dx).clamp(0, w - 1)
            out[i, :, v] = frames[i, :, v][:, r][:, :, c]
    return out
