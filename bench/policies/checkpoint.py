"""A trained checkpoint served through the Policy protocol (bench/policies/protocol.py).

Loads with JSON and safetensors only (no pickle): `config.json` gives the model fields and the
normalisation statistics, `model.safetensors` the inference weights (no decoding heads, the video
expert only up to the layer inference runs). Runs torch on one thread: it lives in evaluation
worker processes, one per core. On `device="cuda"` the model runs on the GPU; the weights are read
on the CPU first (a checkpoint does not remember where it was trained) and actions always come
back as numpy arrays on the CPU.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from bench.core.devices import resolve_device
from bench.core.errors import UserError
from bench.core.vocabulary import VIEWS
from bench.policies.protocol import Observation
from models.config import ModelConfigError, PolicyConfig
from models.registry import build_policy


class CheckpointPolicy:
    """`act(obs)` -> float32 [chunk, A] actions in the env's units, from the current frame."""

    needs_images = True
    needs_privileged = False

    def __init__(self, path: str | Path, device: str = "cpu") -> None:
        torch.set_num_threads(1)
        self.path = Path(path)
        self.device = resolve_device(device)
        config = _read_config(self.path / "config.json")
        weights = self.path / "model.safetensors"
        if not weights.is_file():
            raise UserError(f"{weights}: missing (is the training finished? look for DONE)")
        try:
            self.cfg = PolicyConfig.from_dict(config["model"]).validate()
        except (ModelConfigError, TypeError) as err:
            raise UserError(f"{self.path / 'config.json'}: model: {err}") from None
        kind = self.cfg.interface if self.cfg.architecture == "arps" else self.cfg.architecture
        self.name = f"{kind}:{self.path.name}"
        self.model = build_policy(self.cfg, inference_only=True)
        try:
            self.model.load_state_dict(load_file(str(weights), device="cpu"), strict=True)
        except RuntimeError as err:
            first = str(err).splitlines()[1].strip() if "\n" in str(err) else str(err)
            raise UserError(
                f"{weights}: the weights do not fit the model config.json describes ({first}); "
                "a checkpoint written by an older version of the model code must be retrained"
            ) from None
        self.model.to(self.device).eval()
        # The predictive state Z_t of the last query ([M, C]; ARPS only), for recordings.
        self.last_state: np.ndarray | None = None
        if self.cfg.architecture == "arps" and self.cfg.interface == "arps":
            self.model.interface.register_forward_hook(self._keep_state)
        norm = config["normalization"]
        self.low = np.asarray(norm["action_low"], np.float32)
        self.high = np.asarray(norm["action_high"], np.float32)
        self.proprio_mean = np.asarray(norm["proprio_mean"], np.float32)
        self.proprio_std = np.asarray(norm["proprio_std"], np.float32)
        self.image_size = tuple(config["image_size"])
        self._generator = torch.Generator().manual_seed(0)

    def _keep_state(self, module: torch.nn.Module, args: object, output: tuple) -> None:
        self.last_state = output[0][0].detach().cpu().numpy().astype(np.float32)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """Seeds the flow-matching noise so that an episode is reproducible."""
        self._generator = torch.Generator().manual_seed(int(seed))

    def act(self, obs: Observation) -> np.ndarray:
        frames = torch.from_numpy(np.stack([self._image(obs, view) for view in VIEWS]))[None]
        proprio = (np.asarray(obs.proprio, np.float32) - self.proprio_mean) / self.proprio_std
        if proprio.shape != self.proprio_mean.shape:
            raise UserError(
                f"observation: proprio has shape {proprio.shape}, the checkpoint expects "
                f"{self.proprio_mean.shape}"
            )
        chunk = (
            self.model.predict_chunk(
                frames,
                torch.from_numpy(proprio)[None],
                [obs.instruction],
                generator=self._generator,
            )[0]
            .cpu()
            .numpy()
        )
        return (self.low + (chunk + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)

    def _image(self, obs: Observation, view: str) -> np.ndarray:
        image = obs.images.get(view)
        if image is None:
            raise UserError(f"observation: no {view!r} image (has {sorted(obs.images)})")
        image = np.asarray(image)
        if image.dtype != np.uint8 or tuple(image.shape) != (*self.image_size, 3):
            raise UserError(
                f"observation: {view} image is {image.dtype} {tuple(image.shape)}, the checkpoint "
                f"was trained on uint8 {(*self.image_size, 3)}"
            )
        return image


def _read_config(path: Path) -> dict:
    if not path.is_file():
        raise UserError(f"{path}: missing; not a checkpoint directory")
    try:
        config = json.loads(path.read_text())
    except ValueError as err:
        raise UserError(f"{path}: not valid JSON ({err})") from None
    for key in ("model", "normalization", "image_size"):
        if key not in config:
            raise UserError(f"{path}: missing `{key}`")
    return config
