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

    Output pixel (y, x) of a (window, view) is input pixel (clamp(y + dy), clamp(x + dx)): per
    (window, view) one slice copy of the part that stays inside the image, then the replicated
    edge columns and rows, all plain strided copies (no index gathers). Bit-identical to the
    gather it replaced and about 10x faster on one CPU thread (12 vs 122 ms for 32 windows of
    9 x 2 frames at 64 px under load; docs/journal/2026-12-17-training-throughput.md)."""
    if pad <= 0:
        return frames
    b, _, views, h, w, _ = frames.shape
    shifts = torch.randint(-pad, pad + 1, (b, views, 2), generator=generator).tolist()
    out = torch.empty_like(frames)
    for i in range(b):
        for v in range(views):
            dy = max(-(h - 1), min(h - 1, shifts[i][v][0]))
            dx = max(-(w - 1), min(w - 1, shifts[i][v][1]))
            src, dst = frames[i, :, v], out[i, :, v]
            # Source rows ys..ys+n-1 land on rows yd..yd+n-1 (likewise columns).
            ys, yd, n = (dy, 0, h - dy) if dy >= 0 else (0, -dy, h + dy)
            xs, xd, m = (dx, 0, w - dx) if dx >= 0 else (0, -dx, w + dx)
            dst[:, yd : yd + n, xd : xd + m] = src[:, ys : ys + n, xs : xs + m]
            if dx > 0:  # the columns past the right edge repeat the last column
                dst[:, yd : yd + n, m:] = src[:, ys : ys + n, w - 1 :]
            elif dx < 0:
                dst[:, yd : yd + n, :xd] = src[:, ys : ys + n, :1]
            if dy > 0:  # then the rows past the bottom edge repeat the last row, full width
                dst[:, n:] = dst[:, n - 1 : n]
            elif dy < 0:
                dst[:, :yd] = dst[:, yd : yd + 1]
    return out
