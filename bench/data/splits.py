"""How episodes are split: train/val for policy training (by episode, never by frame), a
60/20/20 train/val/test for the diagnostics' probes, and evenly spaced windows for analyses."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

from bench.core.errors import UserError
from bench.data.episodes import episode_files

VAL_EVERY = 10  # every 10th episode of a task (in seed order) is in the validation split
DIAGNOSTIC_SPLIT = (0.6, 0.2, 0.2)  # train / val / test fractions of the diagnostics' probes
T = TypeVar("T")


def split_of(index_in_task: int, episodes_in_task: int) -> str:
    """Every VAL_EVERY-th episode of a task is for validation; a task with fewer episodes (but
    at least two) gives its last one."""
    if episodes_in_task < VAL_EVERY:
        last = episodes_in_task >= 2 and index_in_task == episodes_in_task - 1
        return "val" if last else "train"
    return "val" if index_in_task % VAL_EVERY == VAL_EVERY - 1 else "train"


def split_files(data_dir: str | Path, split: str) -> list[Path]:
    """Episodes of a split; the split is by episode, never by frame."""
    if split not in ("train", "val", "all"):
        raise ValueError(f"split must be train, val or all, got {split!r}")
    files = episode_files(data_dir)
    per_task: dict[str, int] = {}
    for p in files:
        per_task[p.parent.name] = per_task.get(p.parent.name, 0) + 1
    out, count = [], {}
    for p in files:
        i = count[p.parent.name] = count.get(p.parent.name, -1) + 1
        if split == "all" or split_of(i, per_task[p.parent.name]) == split:
            out.append(p)
    return out


def split_episodes(keys: list[str], seed: int = 0) -> dict[str, str]:
    """Episode key -> "train" / "val" / "test", 60/20/20 by episode, every task spread over the
    splits (each task's episodes are shuffled and interleaved by their rank before the cut)."""
    if len(keys) < 3:
        raise UserError(
            f"the diagnostics need >= 3 episodes for a 60/20/20 split, found {len(keys)}"
        )
    by_task: dict[str, list[str]] = {}
    for key in sorted(keys):
        by_task.setdefault(key.split("/")[0], []).append(key)
    ranked = []
    for task, members in by_task.items():
        rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
        for i, key in enumerate(rng.permutation(members)):
            ranked.append(((i + 0.5) / len(members), task, str(key)))
    order = [key for *_, key in sorted(ranked)]
    n_val = n_test = max(1, round(DIAGNOSTIC_SPLIT[1] * len(order)))
    n_train = len(order) - n_val - n_test
    return {
        k: "train" if i < n_train else "val" if i < n_train + n_val else "test"
        for i, k in enumerate(order)
    }


def evenly_spaced(items: Sequence[T], count: int) -> list[T]:
    """At most `count` items at evenly spaced indices (first and last included), in order."""
    pick = np.unique(np.linspace(0, len(items) - 1, min(count, len(items))).round().astype(int))
    return [items[i] for i in pick]
