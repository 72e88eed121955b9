"""The report's clip timeline, shared by the dataset, the teacher cache and the models.

A training window at raw step t spans 33 raw frames; 9 are sampled with stride 4 (s0..s8). The
causal video latent has temporal factor 4, so there are three latent times: current = s0,
h=1 <-> s1..s4, h=2 <-> s5..s8 (16 raw steps each). Indices past the episode's last frame are
clamped to it.
"""

from __future__ import annotations

import numpy as np

CLIP_FRAMES = 33
SAMPLE_STRIDE = 4
NUM_SAMPLES = 9  # s0..s8
HORIZON_SAMPLES = {1: (1, 2, 3, 4), 2: (5, 6, 7, 8)}  # sample slots averaged per future horizon
TEACHER_CLIP_OFFSETS = (-12, -8, -4, 0)  # causal 4-frame teacher clip ending at endpoint u


def sample_indices(t: int, last: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw frame indices of s0..s8 for a window at t, and which of them are real (not clamped).

    Args:
        t: raw index of the current frame.
        last: index of the episode's last recorded frame.
    """
    raw = t + SAMPLE_STRIDE * np.arange(NUM_SAMPLES)
    return np.minimum(raw, last), raw <= last


def teacher_clip_indices(u: int) -> np.ndarray:
    """Raw frame indices of the causal teacher clip (u-12, u-8, u-4, u), clamped at 0."""
    return np.maximum(u + np.asarray(TEACHER_CLIP_OFFSETS), 0)
