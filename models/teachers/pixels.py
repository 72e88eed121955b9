"""The parameter-free `pixels` field: the no-teacher baseline of the diagnostics.

Each camera is resized to 32 x 32 and cut into the 8 x 8 grid of 4 x 4-pixel cells; a position's
features are its cell's 48 RGB values in [0, 1], averaged over the clip like any image teacher.
"""

from __future__ import annotations

import torch

from models.teachers.base import GRID, TeacherAdapter, to_float_images

CELL = 4  # pixels per cell side


class PixelAdapter(TeacherAdapter):
    """Raw pooled pixels in the 128-position layout (D = 48)."""

    frame_wise = True

    def __init__(self, name: str = "pixels"):
        self.name, self.dim = name, CELL * CELL * 3

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        batch, num_frames = frames.shape[:2]
        x = to_float_images(frames.flatten(0, 1), GRID * CELL, mean=None, std=None)  # [N,3,32,32]
        cells = x.reshape(-1, 3, GRID, CELL, GRID, CELL).permute(0, 2, 4, 3, 5, 1)
        cells = cells.reshape(batch, num_frames, GRID, GRID, self.dim)
        return cells.mean(dim=1)
