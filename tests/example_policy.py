"""A policy the harness loads by import path (docs/policies.md shows this file): copy it, then
replace `act` with your model. Run: --policy example_policy:make_policy?speed=0.5"""

from __future__ import annotations

import hashlib

import numpy as np

from bench.policies.protocol import Observation

Sizes = dict[str, tuple[int, int]]  # camera name -> (height, width)


class LinearPolicy:
    """Actions = speed * tanh(W @ features); features = mean colour of each camera + proprio."""

    name = "linear"
    needs_images = True  # the harness renders both cameras at every query
    needs_privileged = False  # no simulator state: spares a contact query per call

    chunk = 8  # actions per query; the harness executes --replan of them

    def __init__(self, image_sizes: Sizes, weights: np.ndarray, speed: float) -> None:
        self.image_sizes, self.weights, self.speed = image_sizes, weights, speed

    def weights_hash(self) -> str:  # part of the run's identity: other weights, another run
        return hashlib.sha256(self.weights.tobytes()).hexdigest()[:16]

    def reset(self, task: str, instruction: str, seed: int) -> None:
        pass  # a new episode: clear any history, seed any sampling here

    def act(self, obs: Observation) -> np.ndarray:
        for view, (height, width) in self.image_sizes.items():
            assert obs.images[view].shape == (height, width, 3), view
        colours = [obs.images[view].mean(axis=(0, 1)) / 255.0 for view in self.image_sizes]
        features = np.concatenate([*colours, obs.proprio])  # 3 + 3 + 18 values
        action = self.speed * np.tanh(self.weights @ features)  # dx, dy, dz, gripper
        return np.repeat(action[None], self.chunk, axis=0).astype(np.float32)  # [chunk, 4]


def make_policy(
    image_sizes: Sizes, control_mode: str, speed: str = "1.0", seed: str = "0"
) -> LinearPolicy:
    """Called once in every evaluation process; the ?key=value options arrive as strings."""
    if control_mode != "pd_ee_delta_pos":
        raise ValueError(f"this policy acts in pd_ee_delta_pos, the suite uses {control_mode}")
    weights = np.random.default_rng(int(seed)).normal(0.0, 1.0, (4, 24)).astype(np.float32)
    return LinearPolicy(image_sizes, weights, float(speed))
