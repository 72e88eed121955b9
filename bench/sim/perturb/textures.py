"""Procedural textures for the background category: generated, never downloaded."""

from __future__ import annotations

import numpy as np

SIZE = 256


def make_texture(kind: str, color: list[float], color2: list[float], seed: int) -> np.ndarray:
    """A float32 RGBA [SIZE, SIZE, 4] texture in [0, 1] of the given kind and two colours."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    if kind == "solid":
        mask = np.zeros((SIZE, SIZE))
    elif kind == "checker":
        n = int(rng.integers(4, 10))
        mask = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(float)
    elif kind == "stripes":
        n, angle = int(rng.integers(5, 14)), rng.uniform(0, np.pi)
        mask = (np.sin(2 * np.pi * n * (xx * np.cos(angle) + yy * np.sin(angle))) > 0).astype(float)
    elif kind == "noise":
        coarse = rng.uniform(0, 1, size=(16, 16))
        mask = np.kron(coarse, np.ones((SIZE // 16, SIZE // 16)))
    elif kind == "wood":
        rings = np.sin(2 * np.pi * (12 * np.hypot(xx - 0.5, (yy - 0.5) * 0.15) + rng.uniform()))
        mask = 0.5 + 0.5 * rings + 0.1 * rng.normal(size=(SIZE, SIZE))
    else:
        raise ValueError(f"unknown texture {kind!r}")
    mask = np.clip(mask, 0, 1)[..., None]
    rgb = (1 - mask) * np.asarray(color)[None, None] + mask * np.asarray(color2)[None, None]
    alpha = np.ones((SIZE, SIZE, 1))
    return np.concatenate([rgb, alpha], axis=-1).astype(np.float32)
