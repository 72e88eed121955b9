"""The report's teacher field of an episode: one 128 x D field per raw frame as endpoint u.

For endpoint u the teacher sees the causal clip (u-12, u-8, u-4, u) clamped at 0
(`bench.data.timeline.teacher_clip_indices`), one camera at a time; the two 8 x 8 grids are
laid side by side (`models.teachers.two_view_layout`).
"""

from __future__ import annotations

import numpy as np
import torch

from bench.data.timeline import teacher_clip_indices
from models.teachers import TeacherAdapter, two_view_layout


def clip_table(num_frames: int) -> np.ndarray:
    """int64 [T+1, 4]: the clip's raw frame indices for every endpoint u = 0..T."""
    return np.stack([teacher_clip_indices(u) for u in range(num_frames)]).astype(np.int64)


def view_grids(adapter: TeacherAdapter, frames: np.ndarray, batch_size: int) -> torch.Tensor:
    """uint8 [T+1, H, W, 3] of one camera -> float32 [T+1, 8, 8, D], one grid per endpoint.

    Image teachers encode every frame once and average the four grids of each clip (pooling and
    the time mean are both linear, so this equals encoding the clip); video teachers encode
    each clip.
    """
    clips = torch.from_numpy(clip_table(len(frames)))
    video = torch.from_numpy(np.ascontiguousarray(frames))
    out = []
    if adapter.frame_wise:
        for start in range(0, len(video), batch_size):
            out.append(adapter.encode(video[start : start + batch_size, None]).cpu())
        per_frame = torch.cat(out)
        return per_frame[clips].mean(dim=1)
    for start in range(0, len(clips), batch_size):
        out.append(adapter.encode(video[clips[start : start + batch_size]]).cpu())
    return torch.cat(out)


def episode_field(
    adapter: TeacherAdapter, third_person: np.ndarray, wrist: np.ndarray, batch_size: int = 16
) -> np.ndarray:
    """float32 [T+1, 128, D]: the raw (not yet z-scored) field of every endpoint."""
    grids = [view_grids(adapter, frames, batch_size) for frames in (third_person, wrist)]
    return two_view_layout(*grids).numpy().astype(np.float32, copy=False)
