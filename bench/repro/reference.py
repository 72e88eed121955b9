"""The reference job of `repro-check`: a short `quick` training whose weights name the host.

It trains the ARPS default of suites/ablations/arps.yaml at the `quick` profile's shape (the
jepa-mini teacher's width, 64 px, fp32, one seed) for REFERENCE_STEPS steps on REFERENCE_WINDOWS
windows that are drawn here rather than collected: the simulator, the expert and the teacher
are then not part of the check, and the only thing that can make two hosts disagree is the
training's arithmetic. The windows come from numpy's PCG64 stream through integer and exact
float operations, so they are the same bytes on every machine.

`train_reference` returns the hash of the initial weights and of the trained ones
(`bench.core.digests`): initial weights that differ say the initialisation's random draws
(torch's vectorised normal sampler) already follow the instruction set; equal initial weights
and other trained ones say the training's kernels do.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REFERENCE_STEPS = 40
REFERENCE_WINDOWS = 64
TEACHER_DIM = 64  # jepa-mini's width at `quick` (bench/teachers/training.py)
SIZE = 64  # pixels of each view at `quick`
# The ARPS default row's switches (suites/ablations/arps.yaml `defaults`).
SWITCHES = {"interface": "arps", "teacher": "jepa-mini", "num_state_tokens": 32,
            "extract_layer": "mid", "future_target": "both", "state_loss": "both",
            "detach_predictor_input": False, "video_loss_weight": 1.0}  # fmt: skip
NORMALIZATION = {
    "action_low": [-1.0] * 4,
    "action_high": [1.0] * 4,
    "proprio_mean": [0.0] * 18,
    "proprio_std": [1.0] * 18,
}
INSTRUCTION = "push the red cube to the goal region"


class ReferenceWindows:
    """Windows with the WindowDataset contract: a red square (third-person view) and a green
    one (wrist view) drifting over a grey table, actions toward the centre, teacher targets a
    fixed random function of the square's position."""

    def __init__(self, n: int = REFERENCE_WINDOWS, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.start = rng.integers(12, SIZE - 12, size=(n, 2))
        self.velocity = rng.integers(-2, 3, size=(n, 2))
        self.proprio = (rng.random((n, 18)) * 2 - 1).astype(np.float32)
        self.basis = (rng.random((2, 128, TEACHER_DIM)) * 2 - 1).astype(np.float32)
        self.pad = rng.integers(24, 33, size=n)

    def __len__(self) -> int:
        return len(self.start)

    def _centre(self, i: int, slot: int) -> np.ndarray:
        return np.clip(self.start[i] + self.velocity[i] * slot, 6, SIZE - 7)

    def _frames(self, i: int) -> np.ndarray:
        frames = np.full((9, 2, SIZE, SIZE, 3), 110, np.uint8)
        for slot in range(9):
            for view, colour, shift in ((0, (220, 30, 30), 0), (1, (30, 200, 40), 5)):
                cy, cx = np.clip(self._centre(i, slot) + shift, 6, SIZE - 7)
                frames[slot, view, cy - 5 : cy + 5, cx - 5 : cx + 5] = colour
        return frames

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        towards = (SIZE / 2 - self.start[i]) / SIZE  # exact: integers over a power of two
        ramp = np.linspace(1.0, 0.5, 32)[:, None]
        actions = np.concatenate(
            [towards * ramp, np.full((32, 1), self.proprio[i, 0]), np.full((32, 1), 0.5)], 1
        )
        times = [self._centre(i, slot) / SIZE for slot in (0, 2, 6)]
        teacher = np.stack([c[0] * self.basis[0] + c[1] * self.basis[1] for c in times])
        return {
            "frames": torch.from_numpy(self._frames(i)),
            "frame_valid": torch.ones(9, dtype=torch.bool),
            "actions": torch.from_numpy(np.clip(actions, -1, 1).astype(np.float32)),
            "action_pad": torch.arange(32) >= int(self.pad[i]),
            "proprio": torch.from_numpy(self.proprio[i]),
            "instruction": INSTRUCTION,
            "task": "PushCube-v1",
            "episode": i,
            "t": 0,
            "teacher": torch.from_numpy(teacher.astype(np.float32)),
        }


def reference_config(steps: int = REFERENCE_STEPS, threads: int = 1) -> Any:
    """The TrainConfig of the reference job: `quick` with the default row's switches."""
    from bench.training.trainer import resolve_config

    cfg = resolve_config("quick", {**SWITCHES, "steps": steps, "seed": 0})
    return replace(cfg, threads=threads, log_every=steps, ckpt_every=steps)


def train_reference(
    steps: int = REFERENCE_STEPS, threads: int = 1, out: Path | None = None
) -> dict[str, Any]:
    """Trains the reference job (into `out`, else a temporary folder) and returns its figures:
    `initial` and `weights` (hashes of the initial and trained inference weights), `loss` (the
    last logged mean loss), `seconds` and `cpu_seconds` (wall and process CPU time of the
    training alone: CPU time is what a busy machine changes least) and the host class."""
    import torch

    from bench.core.digests import checkpoint_digest, tensors_digest
    from bench.core.host import host_class
    from bench.training.trainer import Trainer, fit

    cfg = reference_config(steps, threads)
    dataset = ReferenceWindows()
    torch.set_num_threads(threads)
    initial = tensors_digest(Trainer(cfg, dataset, TEACHER_DIM).model.inference_state_dict())
    with tempfile.TemporaryDirectory(prefix="repro-check-") as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        start, cpu = time.perf_counter(), time.process_time()
        fit(cfg, dataset, folder, NORMALIZATION, teacher_dim=TEACHER_DIM, progress=False)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        weights = checkpoint_digest(folder)
        loss = _last_loss(folder / "metrics.jsonl")
    return {
        "steps": steps,
        "threads": threads,
        "initial": initial,
        "weights": weights,
        "loss": loss,
        "seconds": round(seconds, 2),
        "cpu_seconds": round(cpu, 2),
        "host": host_class(threads),
    }


def _last_loss(path: Path) -> float | None:
    import json

    lines = path.read_text().splitlines() if path.is_file() else []
    return json.loads(lines[-1]).get("loss") if lines else None
