"""LeRobot's feature statistics (`meta/stats.json`, and the `stats/...` columns of
`meta/episodes`), computed exactly rather than as LeRobot's running estimates.

Each feature gets `min`, `max`, `mean`, `std` (population), `count` (frames) and the quantiles
`q01`, `q10`, `q50`, `q90`, `q99` LeRobot 0.4 records (its quantile normalisation reads them).
Vectors get one value per dimension; images one per channel, shaped [3, 1, 1] and scaled to
[0, 1], as `lerobot.datasets.compute_stats` writes them. Images are uint8, so a per-channel
histogram of 256 bins holds everything their statistics need, over all pixels of all frames.
"""

from __future__ import annotations

from typing import Any

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of N frames of a vector feature, values [N, D] (or [N] for a scalar)."""
    array = np.asarray(values, dtype=np.float64)
    array = array.reshape(len(array), -1)
    stats = {
        "min": array.min(0),
        "max": array.max(0),
        "mean": array.mean(0),
        "std": array.std(0),
        "count": np.array([len(array)]),
    }
    for key, q in QUANTILES.items():
        stats[key] = np.quantile(array, q, axis=0)
    return stats


def channel_histogram(frames: np.ndarray) -> np.ndarray:
    """Per-channel counts of each uint8 value over frames [N, H, W, 3]: int64 [3, 256]."""
    flat = np.asarray(frames).reshape(-1, frames.shape[-1])
    return np.stack([np.bincount(flat[:, c], minlength=256) for c in range(flat.shape[1])])


def image_stats(histogram: np.ndarray, frames: int) -> dict[str, np.ndarray]:
    """Statistics of an image feature from its channel histogram [3, 256] over `frames` frames:
    each [3, 1, 1] in [0, 1] (`count` [1], the frames)."""
    hist = np.asarray(histogram, dtype=np.float64)
    levels = np.arange(256) / 255.0
    total = hist.sum(1)
    mean = (hist * levels).sum(1) / total
    var = (hist * (levels - mean[:, None]) ** 2).sum(1) / total
    seen = hist > 0
    stats = {
        "min": levels[seen.argmax(1)],
        "max": levels[255 - seen[:, ::-1].argmax(1)],
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([frames]),  # in LeRobot's order: before the quantiles
    }
    cumulative = hist.cumsum(1) / total[:, None]
    for key, q in QUANTILES.items():  # the lowest level whose cumulative share reaches q
        stats[key] = levels[(cumulative >= q - 1e-12).argmax(1)]
    return {k: v if k == "count" else v.reshape(-1, 1, 1) for k, v in stats.items()}


def jsonable(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """feature -> statistic -> nested lists, as `meta/stats.json` holds them."""
    return {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in stats.items()}
