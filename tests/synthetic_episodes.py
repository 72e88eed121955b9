"""A small synthetic dataset in the on-disk format of docs/interfaces.md, for the teacher tests.

A coloured square (the "end effector") moves over a textured table driven by piecewise-constant
commands; the third-person camera sees it from above, the wrist camera sees the texture shifted
under it, and the depth map has the square closer than the table. Images, depth and actions are
therefore linked the way a real demonstration links them, at a fraction of the cost.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np

TASKS = ("SynthPush-v1", "SynthLift-v1")


def _episode(rng: np.random.Generator, steps: int, size: int, task_index: int) -> dict:
    # commands held for 15-40 steps, as an expert moving to one waypoint after another
    actions = np.empty((steps, 4), np.float32)
    start = 0
    while start < steps:
        length = int(rng.integers(15, 41))
        actions[start : start + length] = rng.uniform(-1, 1, 4)
        start += length
    actions = np.clip(actions + rng.normal(0, 0.05, actions.shape), -1, 1).astype(np.float32)
    pos = np.zeros((steps + 1, 3), np.float32)
    pos[0] = rng.uniform(-0.5, 0.5, 3)
    pos[1:] = pos[0] + 0.04 * np.cumsum(actions[:, :3], axis=0)
    pos = np.clip(pos, -0.9, 0.9)

    yy, xx = np.mgrid[0:size, 0:size] / (size - 1) * 2 - 1  # [-1, 1]
    table = 0.5 + 0.25 * np.sin(6 * xx) * np.cos(5 * yy)
    colour = np.array([[0.9, 0.2, 0.1], [0.1, 0.3, 0.9]][task_index])
    third, wrist, depth = [], [], []
    for p in pos:
        half = 0.18 + 0.06 * p[2]
        inside = (np.abs(xx - p[0]) < half) & (np.abs(yy - p[1]) < half)
        img = np.repeat(table[..., None], 3, axis=2) * np.array([0.8, 0.75, 0.6])
        img[inside] = colour
        third.append(img)
        shifted = 0.5 + 0.25 * np.sin(6 * (xx * 0.5 + p[0])) * np.cos(5 * (yy * 0.5 + p[1]))
        # the wrist image is tinted by the command being executed (motion blur, gripper state)
        command = actions[min(len(wrist), steps - 1)]
        view = np.stack([shifted, shifted * 0.9, 1 - shifted], axis=-1) * 0.6 + 0.2
        view = view + 0.25 * command[:3]
        view[-size // 4 :] = 0.5 + 0.4 * command[3]  # the gripper fingers at the bottom
        wrist.append(view)
        d = 1.0 + 0.1 * yy
        d = np.where(inside, 0.8 - 0.1 * p[2], d)
        d[0, :] = 0  # a row without readings, as a real sensor has
        depth.append(d)
    noise = rng.normal(0, 0.02, (2, steps + 1, size, size, 3))
    to_u8 = lambda a: (np.clip(a, 0, 1) * 255).astype(np.uint8)  # noqa: E731
    proprio = np.concatenate(
        [np.tile(pos, (1, 4)), np.zeros((steps + 1, 2)), actions[[0] + list(range(steps)), 3:]], 1
    ).astype(np.float32)
    return {
        "obs/third_person": to_u8(np.stack(third) + noise[0]),
        "obs/wrist": to_u8(np.stack(wrist) + noise[1]),
        "obs/third_person_depth": (np.stack(depth) * 1000).astype(np.uint16),
        "actions": actions,
        "proprio": np.concatenate([proprio[:, :15], np.zeros((steps + 1, 3), np.float32)], 1),
        "ee_pos": pos,
    }


def write_dataset(
    root: Path, episodes_per_task: int = 3, steps: int = 60, size: int = 32, seed: int = 0
) -> Path:
    """Writes `DIR/<task>/ep_<seed>.h5` for each task and a `meta.json`; returns DIR."""
    rng = np.random.default_rng(seed)
    lengths = {}
    for ti, task in enumerate(TASKS):
        for s in range(episodes_per_task):
            ep = _episode(rng, steps, size, ti)
            path = root / task / f"ep_{s}.h5"
            path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(path, "w") as f:
                for key, value in ep.items():
                    f.create_dataset(key, data=value)
                f.attrs.update(
                    task=task,
                    instruction=f"do {task}",
                    seed=s,
                    success=True,
                    control_mode="pd_ee_delta_pos",
                    suite_hash="synthetic",
                )
            lengths[f"{task}/ep_{s}"] = steps
    meta = {
        "format_version": 2,
        "episodes": lengths,
        "dataset_hash": hashlib.sha256(json.dumps(lengths, sort_keys=True).encode()).hexdigest()[
            :16
        ],
        "chunk": 32,
        "proprio_mean": [0.0] * 18,
        "proprio_std": [1.0] * 18,
        "resolution": {"third_person": [size, size], "wrist": [size, size]},
    }
    (root / "meta.json").write_text(json.dumps(meta))
    return root
