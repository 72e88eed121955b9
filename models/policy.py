"""The full ARPS-family policy: frozen tokenizer + instruction encoder, video expert, an interface
(what the action expert reads), training-only decoding heads, and the action expert.

Interfaces, by registry name:
- `arps`: Z_t = G_psi(H_t^l) is the action context and the heads' memory (Z_t^(h) per horizon).
- `jepa_dense`: the dense H_t^l is the action context and every head's memory.
- `fast_wam`: the dense first-frame features of the full-depth video expert are the action
  context (the report's starting point); no heads.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext

import torch
import torch.nn.functional as F
from torch import nn

from models import flow
from models.action_expert import ActionExpert
from models.config import ModelConfigError, PolicyConfig
from models.heads import DecodingHeads, rep_loss, state_targets
from models.state_predictor import StatePredictor
from models.text import build_text_encoder
from models.tokenizer import DCTTokenizer, to_unit_range
from models.video_expert import VideoExpert

Timer = Callable[[str], AbstractContextManager[None]]
STAGES = ("latent_encoding", "video_prefill", "state_predictor", "action_denoising")


class Interface(nn.Module):
    """Maps H_t (at `cfg.feature_layer`) to (action-context features, heads' memory per horizon)."""

    feature_width: int
    memory_width: int

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        raise NotImplementedError


class ArpsInterface(Interface):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.detach = cfg.detach_predictor_input
        self.predictor = StatePredictor(cfg)
        self.feature_width = self.memory_width = cfg.state_width

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        z = self.predictor(h.detach() if self.detach else h)
        return z, self.predictor.groups(z)


class DenseInterface(Interface):
    """Dense H_t as the action context (and, for JEPA-dense, as every head's memory)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.horizons = cfg.horizons
        self.feature_width = self.memory_width = cfg.width

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        return h, {horizon: h for horizon in self.horizons}


INTERFACES: dict[str, Callable[[PolicyConfig], Interface]] = {
    "arps": ArpsInterface,
    "jepa_dense": DenseInterface,
    "fast_wam": DenseInterface,
}


class ArpsPolicy(nn.Module):
    """With `inference_only`, nothing that inference does not run is built: no decoding heads, no
    video layers past `cfg.feature_layer`, no video output head."""

    def __init__(self, cfg: PolicyConfig, inference_only: bool = False) -> None:
        super().__init__()
        cfg.validate()
        if cfg.uses_teacher and cfg.teacher_dim <= 0 and not inference_only:
            raise ModelConfigError("teacher_dim", f"teacher {cfg.teacher} needs its width (> 0)")
        self.cfg = cfg
        self.tokenizer = DCTTokenizer(cfg.dct_keep)
        self.text_encoder = build_text_encoder(cfg.text_encoder, cfg.text_dim)
        self.video = VideoExpert(cfg, inference_only)
        self.interface = INTERFACES[cfg.interface](cfg)
        self.heads = (
            DecodingHeads(cfg, self.interface.memory_width)
            if cfg.uses_teacher and not inference_only
            else None
        )
        self.action = ActionExpert(cfg, self.interface.feature_width)

    @property
    def device(self) -> torch.device:
        return self.action.out.weight.device

    def embed_text(self, instructions: Sequence[str]) -> torch.Tensor:
        return self.text_encoder(list(instructions)).to(self.device)

    def compute_loss(
        self, batch: dict, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Every loss term of one training batch (the WindowDataset contract); `loss` is the
        weighted total: w_video L_video + lambda_act L_act + L_state."""
        cfg, dev = self.cfg, self.device
        frames = batch["frames"].to(dev)
        with torch.no_grad():
            latents = self.tokenizer.encode_window(frames)
        image = to_unit_range(frames[:, 0])
        text = self.embed_text(batch["instruction"])
        terms: dict[str, torch.Tensor] = {}
        if cfg.video_loss_weight > 0:
            future = latents[:, 1:].flatten(1, 2)
            t = flow.sample_times(future.shape[0], cfg.time_shift, generator).to(dev)
            noise = torch.randn(future.shape, generator=generator).to(dev)
            h, velocity = self.video.forward_train(  # velocity or clean future, by prediction
                latents[:, 0],
                flow.noisy_sample(future, noise, t),
                t,
                text,
                cfg.feature_layer,
                image,
            )
            target = flow.training_target(future, noise, cfg.flow_prediction)
            terms["video"] = F.mse_loss(velocity, target)
        else:  # No video loss: future tokens cannot reach H_t, so they are not run at all.
            h = self.video.encode_current(latents[:, 0], text, cfg.feature_layer, image)
        features, memories = self.interface(h)
        kvs = self.action.context(text, batch["proprio"].to(dev), features)
        terms["action"] = self.action.loss(
            batch["actions"].to(dev), batch["action_pad"].to(dev), kvs, generator
        )
        if self.heads is not None:
            terms.update(self._state_terms(memories, batch))
        total = cfg.lambda_act * terms["action"]
        if "video" in terms:
            total = total + cfg.video_loss_weight * terms["video"]
        if "state" in terms:
            total = total + terms["state"]
        terms["loss"] = total
        return terms

    def _state_terms(
        self, memories: dict[int, torch.Tensor], batch: dict
    ) -> dict[str, torch.Tensor]:
        if batch.get("teacher") is None:
            raise ValueError(
                f"batch: teacher {self.cfg.teacher} is set but the batch has no `teacher`"
            )
        teacher = batch["teacher"].to(self.device)
        assert self.heads is not None
        preds = self.heads(memories)
        weight = {"abs": self.cfg.lambda_state, "delta": self.cfg.lambda_delta}
        out: dict[str, torch.Tensor] = {}
        state = torch.zeros((), device=self.device)
        for key, pred in preds.items():
            horizon, term = int(key[1]), key.split("_", 1)[1]
            out[f"state_{key}"] = rep_loss(pred, state_targets(teacher, horizon)[term])
            state = state + weight[term] * out[f"state_{key}"]
        out["state"] = state / len(self.cfg.horizons)
        return out

    @torch.no_grad()
    def predict_chunk(
        self,
        frames: torch.Tensor,
        proprio: torch.Tensor,
        instructions: Sequence[str],
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        timer: Timer | None = None,
    ) -> torch.Tensor:
        """Normalised action chunk [B, chunk, A] from the current frame only.

        Args:
            frames: uint8 [B, 2, H, W, 3] (third_person, wrist) at s0.
            proprio: normalised proprio [B, P].
            instructions: B strings.
            noise: initial noise [B, chunk, A]; drawn from `generator` when None.
            timer: `timer(stage)` returns a context manager timing one of `STAGES`.
        """
        cfg, dev = self.cfg, self.device
        stage = timer or (lambda _name: nullcontext())
        features, text = self._encode(frames, instructions, timer)
        with stage("action_denoising"):
            kvs = self.action.context(text, proprio.to(dev), features)
            if noise is None:
                shape = (frames.shape[0], cfg.chunk, cfg.action_dim)
                noise = torch.randn(shape, generator=generator)
            chunk = self.action.sample(kvs, noise.to(dev))
        return chunk.clamp(-1.0, 1.0)

    @torch.no_grad()
    def context_features(
        self, frames: torch.Tensor, proprio: torch.Tensor, instructions: Sequence[str]
    ) -> torch.Tensor:
        """The visual context the action expert reads (Z_t for ARPS, the dense tokens for the
        dense interfaces) for uint8 frames [B, 2, H, W, 3]; proprio is not part of it."""
        return self._encode(frames, instructions)[0]

    def _encode(
        self, frames: torch.Tensor, instructions: Sequence[str], timer: Timer | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The inference path up to the action expert: (interface features, text embedding)."""
        stage = timer or (lambda _name: nullcontext())
        with stage("latent_encoding"):
            image = to_unit_range(frames.to(self.device))
            current = self.tokenizer.tokenize(image)
            text = self.embed_text(instructions)
        with stage("video_prefill"):
            h = self.video.encode_current(current, text, self.cfg.feature_layer, image)
        with stage("state_predictor"):
            features, _ = self.interface(h)
        return features, text

    def inference_state_dict(self) -> dict[str, torch.Tensor]:
        """The parameters inference uses (what `ArpsPolicy(cfg, inference_only=True)` holds)."""
        return {k: v for k, v in self.state_dict().items() if is_inference_key(k, self.cfg)}

    def export_inference(self) -> ArpsPolicy:
        """A fresh inference-only model carrying this model's inference parameters."""
        model = ArpsPolicy(self.cfg, inference_only=True).to(self.device)
        model.load_state_dict(self.inference_state_dict(), strict=True)
        return model.eval()


def is_inference_key(name: str, cfg: PolicyConfig) -> bool:
    """Whether a parameter name belongs to the inference path."""
    if name.startswith("heads.") or re.match(r"video\.(out_norm|out_proj|flow_time)\.", name):
        return False
    layer = re.match(r"video\.blocks\.(\d+)\.", name)
    return layer is None or int(layer.group(1)) < cfg.feature_layer


class StageTimer:
    """Collects wall time per stage of `predict_chunk`, synchronising CUDA at each boundary so
    that asynchronous kernels are charged to the stage that launched them."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.seconds: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        self._sync()
        start = time.perf_counter()
        yield
        self._sync()
        self.seconds[name] += time.perf_counter() - start
