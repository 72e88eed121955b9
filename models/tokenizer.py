"""The frozen latent tokenizer: frames -> latent tokens on the report's timeline.

Each view is cut into an 8 x 8 grid of patches (patch side = image side / 8); every patch and
colour channel keeps its `dct_keep` x `dct_keep` lowest 2-D DCT-II coefficients, so a token holds
3 * dct_keep^2 channels. The two views sit side by side: 8 rows x 16 columns = 128 tokens per
latent time, row-major, third-person view in columns 0..7 and wrist view in columns 8..15 (the
teacher field's layout).

It is fixed, not learned: every ablation sees bit-identical latents with no per-dataset
training, and being linear it makes the report's temporal factor 4 exact and cheap — a future
latent time (s1..s4 or s5..s8) is the tokens of the mean of its four frames. The DCT compacts a
patch's energy into few coefficients like the first stage of a learned VAE does; AC coefficients
are scaled by (1 + u + v) to whiten the roughly 1/f spectrum of natural images, so that the video
flow loss is not dominated by the mean colour.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from models.config import GRID_COLS_PER_VIEW, GRID_ROWS, NUM_VIEWS, TOKENS_PER_TIME

HORIZON_SLOTS = (slice(0, 1), slice(1, 5), slice(5, 9))  # sample slots s0 | s1..s4 | s5..s8


def dct_basis(size: int, keep: int) -> torch.Tensor:
    """The first `keep` rows of the orthonormal DCT-II matrix of a signal of length `size`."""
    n = torch.arange(size, dtype=torch.float64)
    k = torch.arange(keep, dtype=torch.float64)[:, None]
    basis = torch.cos(math.pi * (n + 0.5) * k / size) * math.sqrt(2.0 / size)
    basis[0] /= math.sqrt(2.0)
    return basis.float()


class DCTTokenizer(nn.Module):
    """Parameter-free: holds no state, so checkpoints never carry it."""

    def __init__(self, dct_keep: int) -> None:
        super().__init__()
        self.keep = dct_keep
        self._cache: dict[tuple[int, str], tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def latent_dim(self) -> int:
        return 3 * self.keep**2

    def _basis(self, patch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        key = (patch, str(device))
        if key not in self._cache:
            freq = torch.arange(self.keep)
            gain = (1.0 + freq[:, None] + freq[None, :]).float() / patch
            self._cache[key] = (dct_basis(patch, self.keep).to(device), gain.to(device))
        return self._cache[key]

    def tokenize(self, images: torch.Tensor) -> torch.Tensor:
        """images: float in [-1, 1], [N, 2, H, W, 3] -> tokens [N, 128, C]."""
        n, views, h, w, _ = images.shape
        if (
            views != NUM_VIEWS
            or h % GRID_ROWS
            or w % GRID_COLS_PER_VIEW
            or h // GRID_ROWS != w // GRID_COLS_PER_VIEW
        ):
            raise ValueError(
                f"frames: expected [N, {NUM_VIEWS}, H, W, 3] with square patches of an "
                f"{GRID_ROWS}x{GRID_COLS_PER_VIEW} grid, got {tuple(images.shape)}"
            )
        p = h // GRID_ROWS
        basis, gain = self._basis(p, images.device)
        x = images.reshape(n, views, GRID_ROWS, p, GRID_COLS_PER_VIEW, p, 3)
        # -> [N, rows, views, cols, channel, p, p]: row-major over the 8 x 16 side-by-side grid.
        x = x.permute(0, 2, 1, 4, 6, 3, 5)
        coef = basis @ x @ basis.T * gain
        return coef.reshape(n, TOKENS_PER_TIME, self.latent_dim)

    def encode_current(self, frames: torch.Tensor) -> torch.Tensor:
        """frames: uint8 [B, 2, H, W, 3] (s0 only) -> [B, 128, C]."""
        return self.tokenize(to_unit_range(frames))

    def encode_window(self, frames: torch.Tensor) -> torch.Tensor:
        """frames: uint8 [B, 9, 2, H, W, 3] (s0..s8) -> [B, 3, 128, C] (current, h=1, h=2)."""
        # The tokenizer and the map to [-1, 1] are linear, so the mean of four frames' tokens is
        # the tokens of their mean: average the raw frames over each latent time's slots first,
        # then rescale 3 latent times rather than 9 frames (a tenth of a quick training step
        # went to rescaling and gathering the nine frames). The sums are taken from the uint8
        # frames straight into float32, with no float copy of all nine frames: a sum of at most
        # four values of 0..255 is exact in float32 and so is the division by 1 or 4, so this is
        # bit-identical to the mean of the converted frames.
        frames = _require_uint8(frames)
        times = torch.stack(
            [
                frames[:, slots].sum(dim=1, dtype=torch.float32) / (slots.stop - slots.start)
                for slots in HORIZON_SLOTS
            ],
            dim=1,
        )
        b = times.shape[0]
        times = pixels_to_unit(times.flatten(0, 1))
        return self.tokenize(times).view(b, len(HORIZON_SLOTS), TOKENS_PER_TIME, -1)


def to_unit_range(frames: torch.Tensor) -> torch.Tensor:
    """uint8 [0, 255] -> float [-1, 1]."""
    return pixels_to_unit(_require_uint8(frames).float())


def pixels_to_unit(pixels: torch.Tensor) -> torch.Tensor:
    """Float pixel values in [0, 255] (e.g. a mean of frames) -> [-1, 1]."""
    return pixels / 127.5 - 1.0


def _require_uint8(frames: torch.Tensor) -> torch.Tensor:
    if frames.dtype != torch.uint8:
        raise ValueError(f"frames: expected uint8 images, got {frames.dtype}")
    return frames
