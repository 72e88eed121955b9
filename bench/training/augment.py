"""Training-time image augmentation (the recipe, not the model: evaluation never applies it).

`random_shift` is DrQ's random shift: each view of each window is translated by up to `pad`
pixels in x and y, borders repeating the edge pixels (replicate-pad then crop). One shift per
(window, view), shared by all nine frames s0..s8 of the window, so the video objective still sees
one consistent camera over time. With ~100 demonstrations it is what keeps a pixel policy from
memorising the exact pixel position of each training scene.

`color_jitter` changes brightness, contrast, saturation and the gain of each colour channel of
each (window, view), again once for all frames of the window. Every demonstration is recorded
under one lighting and one table and floor, so without it a pixel policy meets a new light or
texture as a new scene: at `quick`, a light or background level of the suite moved the action
chunk of the plain conv BC and of the ARPS default as far as another episode of the task does
(the invariance analysis, docs/analyze.md). It is a switch of the training recipe, the same for
every family (`augment_color`, off by default).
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


GREY_WEIGHTS = torch.tensor([0.299, 0.587, 0.114])  # ITU-R 601 luma


def color_jitter(frames: torch.Tensor, strength: float, generator: torch.Generator) -> torch.Tensor:
    """frames: uint8 [B, T, V, H, W, C] -> the same shape, each (window, view) recoloured.

    Per (window, view), factors drawn uniformly from [1 - s, 1 + s] (s = `strength`): brightness
    (multiplies every channel), contrast (scales the distance to the image's mean grey), and
    saturation (scales the distance to each pixel's grey); and one gain per colour channel from
    [1 - s / 2, 1 + s / 2] (a tinted light). Applied in that order, then rounded and clipped
    to [0, 255]. strength 0 returns the frames untouched."""
    if strength <= 0:
        return frames
    b, _, views, _, _, channels = frames.shape

    def draw(*shape: int, spread: float = strength) -> torch.Tensor:
        u = torch.rand((b, views, *shape), generator=generator)
        return (1.0 + spread * (2.0 * u - 1.0)).view(b, 1, views, 1, 1, shape[0] if shape else 1)

    brightness, contrast, saturation = draw(), draw(), draw()
    gain = draw(channels, spread=strength / 2)
    x = frames.float() * brightness
    mean = x.mean(dim=(1, 3, 4, 5), keepdim=True)
    x = (x - mean) * contrast + mean
    grey = (x * GREY_WEIGHTS).sum(-1, keepdim=True)  # RGB frames
    x = (x - grey) * saturation + grey
    x = x * gain
    return x.round_().clamp_(0, 255).to(torch.uint8)
