"""Z_t at inference, read and perturbed through a forward hook on `model.interface`.

`Interface.forward(h)` returns `(features, per_horizon)`; `features` is what the action expert
reads: Z_t [B, M, C] for ARPS, the dense features [B, 128, C] for jepa_dense / fast_wam. A hook
sees exactly what inference feeds the action expert, for every interface, without changing the
model's code. It also keeps the interface's input, the video expert's hidden states H_t of the
current tokens at the feature layer [B, 128, width]: the features before the state predictor.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from bench.core.errors import UserError
from bench.core.vocabulary import VIEWS
from bench.policies.checkpoint import CheckpointPolicy
from bench.policies.protocol import Observation

Perturb = Callable[[torch.Tensor], torch.Tensor]
BATCH = 32  # samples per forward pass when encoding many observations


class StateTap:
    """While active (a context manager), keeps the last features of `model.interface` in `last`
    and, when `perturb` is given, hands the action expert `perturb(features)` instead."""

    def __init__(self, model: torch.nn.Module, perturb: Perturb | None = None) -> None:
        self.model, self.perturb = model, perturb
        self.last: torch.Tensor | None = None
        self.last_input: torch.Tensor | None = None  # H_t, what the interface read
        self._handle: Any = None

    def __enter__(self) -> StateTap:
        if not hasattr(self.model, "interface"):
            raise UserError(
                f"{type(self.model).__name__} has no state interface to read or perturb (the "
                "plain conv BC): only the invariance analysis applies to it"
            )
        self._handle = self.model.interface.register_forward_hook(self._hook)
        return self

    def __exit__(self, *exc: object) -> None:
        self._handle.remove()
        self._handle = None

    def _hook(self, module: torch.nn.Module, args: Any, output: Any) -> Any:
        features, per_horizon = output
        self.last_input = args[0].detach()
        if self.perturb is not None:
            features = self.perturb(features)
        self.last = features.detach()
        return features, per_horizon


def encode(
    policy: CheckpointPolicy,
    third_person: np.ndarray,
    wrist: np.ndarray,
    proprio: np.ndarray,
    instructions: Sequence[str],
    source: str = "observations",
) -> np.ndarray:
    """The states float32 [n, tokens, C] the checkpoint computes from n raw observations.

    Args:
        third_person, wrist: uint8 [n, H, W, 3] at the checkpoint's training resolution.
        proprio: raw (not normalised) proprio [n, P]; normalised with the checkpoint's statistics.
        instructions: n strings.
        source: where the observations come from, for error messages.
    """
    return encode_with_video(policy, third_person, wrist, proprio, instructions, source)[0]


def encode_with_video(
    policy: CheckpointPolicy,
    third_person: np.ndarray,
    wrist: np.ndarray,
    proprio: np.ndarray,
    instructions: Sequence[str],
    source: str = "observations",
) -> tuple[np.ndarray, np.ndarray | None]:
    """`encode`'s states and, for a model with an interface, the video expert's H_t that the
    interface read, float32 [n, 128, width] (None for the plain conv BC)."""
    _check_inputs(policy, third_person, wrist, proprio, source)
    frames, normed = _model_inputs(policy, third_person, wrist, proprio)
    if not hasattr(policy.model, "interface"):
        return _image_features(policy, frames, normed, instructions), None
    out, video = [], []
    with StateTap(policy.model) as tap:
        for start in range(0, len(frames), BATCH):
            end = start + BATCH
            # The flow-matching noise only shapes the actions; Z_t does not depend on it.
            policy.model.predict_chunk(
                frames[start:end],
                normed[start:end],
                list(instructions[start:end]),
                generator=torch.Generator().manual_seed(0),
            )
            assert tap.last is not None and tap.last_input is not None
            out.append(tap.last.float().cpu().numpy())
            video.append(tap.last_input.float().cpu().numpy())
    return np.concatenate(out), np.concatenate(video)


def _check_inputs(
    policy: CheckpointPolicy,
    third_person: np.ndarray,
    wrist: np.ndarray,
    proprio: np.ndarray,
    source: str,
) -> None:
    """Images at the checkpoint's resolution and proprio of its width, or a clear error."""
    size = (*policy.image_size, 3)
    for view, images in zip(VIEWS, (third_person, wrist), strict=True):
        if images.dtype != np.uint8 or tuple(images.shape[1:]) != size:
            raise UserError(
                f"{source}: {view} images are {images.dtype} {tuple(images.shape[1:])}, the "
                f"checkpoint {policy.path} was trained on uint8 {size}"
            )
    if proprio.shape[1:] != policy.proprio_mean.shape:
        raise UserError(
            f"{source}: proprio has shape {proprio.shape[1:]}, the checkpoint {policy.path} "
            f"expects {policy.proprio_mean.shape}"
        )


def _image_features(
    policy: CheckpointPolicy,
    frames: torch.Tensor,
    normed: torch.Tensor,
    instructions: Sequence[str],
) -> np.ndarray:
    """The state of a model without an interface (the plain conv BC): the image features its MLP
    reads, [n, 1, C]."""
    out = []
    for start in range(0, len(frames), BATCH):
        end = start + BATCH
        with torch.no_grad():
            features = policy.model.context_features(
                frames[start:end], normed[start:end], list(instructions[start:end])
            )
        if features is None:
            raise UserError(f"{policy.path}: the blind control reads no images: it has no state")
        out.append(features.float().cpu().numpy()[:, None])
    return np.concatenate(out)


def predict_chunks(
    policy: CheckpointPolicy,
    third_person: np.ndarray,
    wrist: np.ndarray,
    proprio: np.ndarray,
    instructions: Sequence[str],
    noise_seeds: Sequence[int],
) -> np.ndarray:
    """The normalised action chunks float32 [n, chunk, A] the checkpoint predicts from n raw
    observations (as `encode` takes them), sample i denoised from the noise of seed
    `noise_seeds[i]`: observations given the same seed differ in their chunks only through what
    the policy sees."""
    frames, normed = _model_inputs(policy, third_person, wrist, proprio)
    cfg = policy.model.cfg
    noise = torch.stack([
        torch.randn((cfg.chunk, cfg.action_dim), generator=torch.Generator().manual_seed(int(s)))
        for s in noise_seeds
    ])  # fmt: skip
    out = []
    for start in range(0, len(frames), BATCH):
        end = start + BATCH
        chunk = policy.model.predict_chunk(
            frames[start:end], normed[start:end], list(instructions[start:end]),
            noise=noise[start:end],
        )  # fmt: skip
        out.append(chunk.float().cpu().numpy())
    return np.concatenate(out)


def _model_inputs(
    policy: CheckpointPolicy, third_person: np.ndarray, wrist: np.ndarray, proprio: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames uint8 [n, 2, H, W, 3] and proprio normalised with the checkpoint's statistics."""
    frames = torch.from_numpy(np.stack([third_person, wrist], axis=1))
    normed = torch.from_numpy(((proprio - policy.proprio_mean) / policy.proprio_std).astype("f4"))
    return frames, normed


def state_rms(states: np.ndarray) -> float:
    """Root mean square over every element of a set of states: the noise scale of dose 1."""
    return float(np.sqrt(np.mean(np.square(states, dtype=np.float64))))


def noise_generator(seed: int) -> torch.Generator:
    """The state-noise stream of one episode: a function of its seed only, and independent of
    the policy's flow-matching stream (which is seeded by the plain seed)."""
    digest = hashlib.blake2b(f"state-noise/{int(seed)}".encode(), digest_size=8).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest, "little") >> 1)


class StateNoisePolicy:
    """A checkpoint policy whose Z_t gets `dose * rms * N(0, 1)` added at every query.

    The noise is drawn from a generator seeded by the episode seed, so every dose scales the same
    normal draws (paired doses), and at dose 0 no hook perturbs anything: the policy is exactly
    the unperturbed one. `last_state` is the (perturbed) state of the latest query [tokens, C].
    """

    needs_images = True
    needs_privileged = False

    def __init__(self, policy: CheckpointPolicy, dose: float, rms: float) -> None:
        if dose < 0 or not np.isfinite(dose) or rms < 0 or not np.isfinite(rms):
            raise ValueError(f"dose and rms must be finite and >= 0, got {dose}, {rms}")
        self.policy, self.dose, self.rms = policy, float(dose), float(rms)
        self.name = f"{policy.name}+state_noise_{dose:g}"
        self.last_state: np.ndarray | None = None
        self._generator = noise_generator(0)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self.policy.reset(task, instruction, seed)
        self._generator = noise_generator(seed)

    def act(self, obs: Observation) -> np.ndarray:
        perturb = self._perturb if self.dose > 0 else None
        with StateTap(self.policy.model, perturb) as tap:
            chunk = self.policy.act(obs)
        assert tap.last is not None
        self.last_state = tap.last[0].float().cpu().numpy()
        return chunk

    def _perturb(self, z: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(z.shape, generator=self._generator, dtype=torch.float32)
        return z + (self.dose * self.rms) * noise.to(device=z.device, dtype=z.dtype)
