"""Side-by-side renders of a variant and its clean twin (both cameras, same seed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from bench.core.vocabulary import VIEWS
from bench.sim.env import SuiteEnv
from bench.suite import Suite, Variant


def render_pair(suite: Suite, variant: Variant) -> dict[str, dict[str, np.ndarray]]:
    """Clean and perturbed first observations of a variant's episode."""

    env = SuiteEnv(suite, variant.task)
    try:
        out = {}
        for label, v in (("clean", variant.clean_twin()), ("perturbed", variant)):
            env.reset(v)
            out[label] = env.render()
        return out
    finally:
        env.close()


def render_side_by_side(suite: Suite, variant: Variant, path: str | Path, scale: int = 3) -> Path:
    """Writes [clean third-person | perturbed third-person | clean wrist | perturbed wrist]."""
    pair = render_pair(suite, variant)
    tiles = [pair[a][cam] for cam in VIEWS for a in ("clean", "perturbed")]
    h = max(t.shape[0] for t in tiles)
    row = np.concatenate([np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles], 1)
    img = Image.fromarray(row).resize((row.shape[1] * scale, h * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    for i, label in enumerate(("clean", "perturbed", "clean wrist", "perturbed wrist")):
        draw.text((i * img.width // 4 + 4, 4), label, fill=(255, 255, 0))
    draw.text((4, img.height - 14), variant.id, fill=(255, 255, 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path
