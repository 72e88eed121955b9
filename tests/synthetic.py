"""A synthetic dataset with exactly the WindowDataset contract (docs/interfaces.md), for tests.

Each window shows a red square (third-person view) and a green one (wrist view) drifting over a
grey table; the action chunk moves toward the square and depends on the instruction, so the
policy has something real to learn from frames, proprio and language. Teacher targets, when
asked for, are a fixed random function of the square's position at each latent time.
"""

from __future__ import annotations

from pathlib import Path

import torch

INSTRUCTIONS = ("push the red cube to the goal region", "pull the red cube back to the goal region")
NORMALIZATION = {  # the statistics bench.data.collect.write_meta records, in config.json's layout
    "action_low": [-1.0, -1.0, -1.0, -0.5],
    "action_high": [1.0, 1.0, 1.0, 0.5],
    "proprio_mean": [0.1 * i for i in range(18)],
    "proprio_std": [1.0 + 0.05 * i for i in range(18)],
}


class SyntheticWindows:
    """`len` windows of uint8 frames [9, 2, size, size, 3] with actions [32, 4] in [-1, 1]."""

    def __init__(self, n: int = 32, size: int = 64, teacher_dim: int = 0, seed: int = 0) -> None:
        gen = torch.Generator().manual_seed(seed)
        self.size, self.teacher_dim = size, teacher_dim
        self.start = torch.rand(n, 2, generator=gen) * 0.6 + 0.2  # square centre in [0.2, 0.8]
        self.velocity = (torch.rand(n, 2, generator=gen) - 0.5) * 0.04
        self.task = torch.randint(0, 2, (n,), generator=gen)
        self.proprio = torch.randn(n, 18, generator=gen)
        self.teacher_basis = torch.randn(2, 128, max(teacher_dim, 1), generator=gen)

    def __len__(self) -> int:
        return len(self.start)

    def centre(self, i: int, slot: int) -> torch.Tensor:
        return (self.start[i] + self.velocity[i] * slot).clamp(0.05, 0.95)

    def _frame(self, centre: torch.Tensor) -> torch.Tensor:
        s = self.size
        img = torch.full((2, s, s, 3), 110, dtype=torch.uint8)
        half = max(2, s // 10)
        for view, colour, offset in ((0, (220, 30, 30), 0.0), (1, (30, 200, 40), 0.1)):
            cy, cx = ((centre + offset).clamp(0.05, 0.95) * s).long().tolist()
            img[view, max(0, cy - half) : cy + half, max(0, cx - half) : cx + half] = torch.tensor(
                colour, dtype=torch.uint8
            )
        return img

    def __getitem__(self, i: int) -> dict:
        frames = torch.stack([self._frame(self.centre(i, slot)) for slot in range(9)])
        direction = (torch.tensor([0.5, 0.5]) - self.start[i]) * (
            1.0 if self.task[i] == 0 else -1.0
        )
        ramp = torch.linspace(1.0, 0.5, 32)[:, None]
        actions = torch.cat(
            [direction * 2 * ramp, self.proprio[i, :1].tanh().expand(32, 1), ramp.sign() * 0.5], 1
        ).clamp(-1, 1)
        item = {
            "frames": frames,
            "frame_valid": torch.ones(9, dtype=torch.bool),
            "actions": actions.float(),
            "action_pad": torch.arange(32) >= 28
            if i % 4 == 0
            else torch.zeros(32, dtype=torch.bool),
            "proprio": self.proprio[i],
            "instruction": INSTRUCTIONS[int(self.task[i])],
            "task": ("PushCube-v1", "PullCube-v1")[int(self.task[i])],
            "episode": i,
            "t": 0,
        }
        if self.teacher_dim:
            times = [self.centre(i, 0), self.centre(i, 2.5), self.centre(i, 6.5)]
            item["teacher"] = torch.stack(
                [c[0] * self.teacher_basis[0] + c[1] * self.teacher_basis[1] for c in times]
            )
        return item


def write_synthetic_dataset(out: Path, episodes: int = 3, steps: int = 20, size: int = 32) -> Path:
    """Writes episodes in the on-disk demonstration format of docs/interfaces.md (one HDF5 file
    per episode plus meta.json), so the real `bench.data.windows.WindowDataset` can read them."""
    import json

    import h5py
    import numpy as np

    rng = np.random.default_rng(0)
    lengths = {}
    for seed in range(episodes):
        path = out / "PushCube-v1" / f"ep_{seed}.h5"
        path.parent.mkdir(parents=True, exist_ok=True)
        frames = rng.integers(0, 255, (steps + 1, size, size, 3), dtype=np.uint8)
        with h5py.File(path, "w") as f:
            f.create_dataset("obs/third_person", data=frames)
            f.create_dataset("obs/wrist", data=frames[:, ::-1].copy())
            f.create_dataset("proprio", data=rng.normal(size=(steps + 1, 18)).astype(np.float32))
            f.create_dataset("ee_pos", data=np.zeros((steps + 1, 3), np.float32))
            f.create_dataset("actions", data=rng.uniform(-1, 1, (steps, 4)).astype(np.float32))
            f.attrs.update({"task": "PushCube-v1", "instruction": INSTRUCTIONS[0], "seed": seed,
                            "success": True, "control_mode": "pd_ee_delta_pos"})  # fmt: skip
        lengths[f"PushCube-v1/ep_{seed}"] = steps
    meta = {
        "resolution": {"third_person": [size, size], "wrist": [size, size]},
        "chunk": 32,
        "episodes": lengths,
        **NORMALIZATION,
    }
    (out / "meta.json").write_text(json.dumps(meta))
    return out
