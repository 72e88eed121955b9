"""The episode files of a dataset: listing, keys, reading, and the dataset's meta.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py

from bench.core.errors import UserError

FORMAT_VERSION = 2  # 2: proprio carries the observed goal position (18 channels, was 15)


def episode_files(data_dir: str | Path) -> list[Path]:
    """Every recorded episode, sorted by task then seed."""
    files = list(Path(data_dir).glob("*/ep_*.h5"))
    return sorted(files, key=lambda p: (p.parent.name, int(p.stem.split("_")[1])))


def episode_key(path: Path) -> str:
    """`<task>/ep_<seed>`, the key the teacher cache uses."""
    return f"{path.parent.name}/{path.stem}"


def read_episode(
    path: str | Path, images: bool = True, views: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """Loads one episode into memory: every stored image stream, or only `views`."""
    with h5py.File(path, "r") as f:
        ep = {k: f[k][()] for k in ("proprio", "ee_pos", "actions")}
        if images:
            ep.update({k: f[f"obs/{k}"][()] for k in f["obs"] if views is None or k in views})
        ep["attrs"] = dict(f.attrs)
    return ep


def load_meta(data_dir: str | Path) -> dict[str, Any]:
    path = Path(data_dir) / "meta.json"
    if not path.is_file():
        raise UserError(
            f"{path} is missing: collect the dataset first "
            f"(perturbation-suite collect SUITE --out {data_dir})"
        )
    return json.loads(path.read_text())


def window_starts(meta: dict[str, Any], key: str) -> int:
    """How many training windows episode `key` has: one per step up to its first success. The
    hold recorded after the success (docs/data.md) supervises only the tails of earlier chunks,
    as an evaluation episode ends at its first success; without a hold, every step."""
    return int(meta.get("success_steps", {}).get(key, meta["episodes"][key]))
