"""Demonstration frames held in memory at the mini teachers' resolution, for their training."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from bench.data.episodes import episode_key
from bench.teachers.episodes import list_episodes, read_depth, read_views
from models.teachers.base import to_float_images

_CHUNK = 256  # frames resized per call


@dataclass
class FrameBank:
    """Frames of the training episodes.

    Attributes:
        keys: episode keys, in the order of the lists below.
        views: per episode, uint8 [T+1, 2, S, S, 3] (third_person, wrist).
        depth: per episode, float32 [T+1, c, c] third-person log-depth in metres, NaN where the
            sensor had no reading; None when not loaded.
    """

    keys: list[str]
    views: list[np.ndarray]
    depth: list[np.ndarray] | None

    def __post_init__(self) -> None:
        lengths = np.array([len(v) for v in self.views])
        self._episode = np.repeat(np.arange(len(lengths)), lengths)
        self._time = np.concatenate([np.arange(n) for n in lengths])

    @property
    def num_frames(self) -> int:
        return len(self._time)

    def sample(self, rng: np.random.Generator, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(episode index, frame index) of `batch` frames drawn uniformly."""
        pick = rng.integers(0, self.num_frames, batch)
        return self._episode[pick], self._time[pick]


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 [N, H, W, 3] -> uint8 [N, size, size, 3] (antialiased bilinear, as the adapters)."""
    out = []
    for start in range(0, len(frames), _CHUNK):
        x = to_float_images(torch.from_numpy(frames[start : start + _CHUNK]), size, None, None)
        out.append((x * 255).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy())
    return np.concatenate(out)


def log_depth_cells(depth_mm: np.ndarray, size: int) -> np.ndarray:
    """uint16 [N, H, W] millimetres -> float32 [N, size, size] log metres of the mean valid depth
    of each cell; NaN for cells with less than half of their pixels valid."""
    d = torch.from_numpy(depth_mm.astype(np.float32) / 1000.0)[:, None]
    valid = (d > 0).float()
    total, frac = F.adaptive_avg_pool2d(d * valid, size), F.adaptive_avg_pool2d(valid, size)
    mean = total / frac.clamp(min=1e-6)
    out = torch.where(frac >= 0.5, torch.log(mean.clamp(min=1e-3)), torch.nan)
    return out[:, 0].numpy()


def load_bank(
    data_dir: str | Path, image_size: int, depth_size: int | None, max_frames: int
) -> FrameBank:
    """Reads every `k`-th episode, k chosen so at most `max_frames` frames are kept."""
    files = list_episodes(data_dir)
    stride = max(1, math.ceil(len(files) * _mean_length(files) / max_frames))
    keys, views, depth = [], [], []
    for path in files[::stride]:
        third, wrist = read_views(path)
        views.append(
            np.stack([resize_frames(third, image_size), resize_frames(wrist, image_size)], 1)
        )
        if depth_size:
            depth.append(log_depth_cells(read_depth(path), depth_size))
        keys.append(episode_key(path))
    return FrameBank(keys, views, depth if depth_size else None)


def _mean_length(files: list[Path]) -> float:
    import h5py

    sample = files[:: max(1, len(files) // 8)]
    lengths = []
    for path in sample:
        with h5py.File(path, "r") as f:
            lengths.append(f["obs/third_person"].shape[0] if "obs/third_person" in f else 1)
    return float(np.mean(lengths))
