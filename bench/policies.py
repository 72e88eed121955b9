"""Policies the rollout engine serves, resolved from a spec: `expert`, `random` or a checkpoint."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from bench.errors import UserError
from bench.policy import Observation, Policy


class RandomPolicy:
    """Uniform random actions in [-1, 1], seeded by the episode seed (a floor for tables).

    With `needs_images=True` (spec `random:images`) it is handed rendered cameras at every query
    like a pixel policy, which makes it the null policy of harness benchmarks.
    """

    name = "random"
    needs_privileged = False

    def __init__(self, chunk: int = 8, action_dim: int = 4, needs_images: bool = False) -> None:
        self.chunk, self.action_dim, self.needs_images = chunk, action_dim, needs_images
        self._rng = np.random.default_rng(0)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: Observation) -> np.ndarray:
        if self.needs_images and not obs.images:
            raise ValueError("random:images expects rendered cameras")
        return self._rng.uniform(-1, 1, size=(self.chunk, self.action_dim)).astype(np.float32)


def load_policy(spec: str) -> Policy:
    """`expert`, `random`, or the path of a trained checkpoint directory."""
    if spec == "expert":
        from bench.experts import ExpertPolicy

        return ExpertPolicy()
    if spec == "random":
        return RandomPolicy()
    if spec == "random:images":
        return RandomPolicy(needs_images=True)
    path = Path(spec)
    if not (path / "config.json").is_file():
        raise UserError(
            f"policy {spec!r}: expected 'expert', 'random' or a checkpoint directory "
            f"with config.json and model.safetensors"
        )
    from bench.checkpoint_policy import CheckpointPolicy

    return CheckpointPolicy(path)


def policy_identity(spec: str) -> str:
    """What makes two policies the same: the name, or a hash of the checkpoint's files."""
    if spec in ("expert", "random", "random:images"):
        return spec
    path = Path(spec)
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        f = path / name
        if f.is_file():
            h.update(f.read_bytes())
    return f"checkpoint:{h.hexdigest()[:16]}"
