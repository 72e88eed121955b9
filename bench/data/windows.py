"""Training windows: the samples policies train on, read from a dataset directory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bench.core.errors import UserError
from bench.core.vocabulary import CHUNK, VIEWS
from bench.data.episodes import episode_key, load_meta, read_episode, window_starts
from bench.data.splits import split_files
from bench.data.timeline import sample_indices
from bench.teachers.cache import TeacherCache


class WindowDataset:
    """Training windows on the report's timeline (see docs/interfaces.md for the contract).

    Args:
        data_dir: a collected dataset.
        split: "train", "val" or "all".
        teacher: a teacher name or an object with `targets(episode_key, t)`; adds `teacher`.
        chunk: action chunk length.
    """

    def __init__(
        self, data_dir: str | Path, split: str = "train", teacher: Any = None, chunk: int = CHUNK
    ) -> None:
        self.data_dir, self.split, self.chunk = Path(data_dir), split, chunk
        self.meta = load_meta(data_dir)
        self.files = split_files(data_dir, split)
        if not self.files:
            raise UserError(f"{data_dir} has no episodes in split {split!r}")
        self.teacher = self._open_teacher(teacher)
        self._mean = np.asarray(self.meta["proprio_mean"], np.float32)
        self._std = np.asarray(self.meta["proprio_std"], np.float32)
        self._episodes: dict[int, dict[str, Any]] = {}
        self.index = [
            (i, t)
            for i, p in enumerate(self.files)
            for t in range(window_starts(self.meta, episode_key(p)))
        ]

    def _open_teacher(self, teacher: Any) -> Any:
        if teacher is None or teacher == "none":
            return None
        if isinstance(teacher, str):
            return TeacherCache.open(self.data_dir, teacher)
        return teacher

    def __len__(self) -> int:
        return len(self.index)

    def episode(self, i: int) -> dict[str, Any]:
        if i not in self._episodes:
            self._episodes[i] = read_episode(self.files[i], views=VIEWS)  # no depth
        return self._episodes[i]

    def __getitem__(self, idx: int) -> dict[str, Any]:
        import torch

        i, t = self.index[idx]
        ep = self.episode(i)
        last = ep["proprio"].shape[0] - 1
        frames_idx, valid = sample_indices(t, last)
        frames = np.stack([ep["third_person"][frames_idx], ep["wrist"][frames_idx]], axis=1)
        actions, pad = _chunk(ep["actions"], t, self.chunk)
        item = {
            "frames": torch.from_numpy(frames),
            "frame_valid": torch.from_numpy(valid),
            "actions": torch.from_numpy(actions),
            "action_pad": torch.from_numpy(pad),
            "proprio": torch.from_numpy((ep["proprio"][t] - self._mean) / self._std),
            "instruction": str(ep["attrs"]["instruction"]),
            "task": str(ep["attrs"]["task"]),
            "episode": i,
            "t": t,
        }
        if self.teacher is not None:
            key = episode_key(self.files[i])
            item["teacher"] = torch.from_numpy(np.asarray(self.teacher.targets(key, t), np.float32))
        return item


def _chunk(actions: np.ndarray, t: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Actions t..t+n-1 (already in [-1, 1]); past the end the last action is repeated and the
    steps are marked as padding (losses ignore them)."""
    real = actions[t : t + n]
    out = np.repeat(real[-1:], n, axis=0).astype(np.float32)
    out[: len(real)] = real
    pad = np.ones(n, bool)
    pad[: len(real)] = False
    return out, pad
