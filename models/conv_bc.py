"""The plain convolutional behaviour-cloning baseline and its blind control.

The floor a world-action model has to beat on the same demonstrations: per view a small CNN
ending in a spatial softmax (expected image coordinates of learned keypoints, as in robomimic's
and diffusion_policy's image encoders), concatenated with proprio and the instruction embedding,
and an MLP regressing the whole normalised action chunk (MSE over the unpadded steps). No video
objective, no predictive state, no flow matching.

With `blind=True` the image encoders are not built and the MLP sees proprio and the instruction
only: the control that says how far a task can be solved without looking.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from models.config import PolicyConfig
from models.stem import conv_unit
from models.text import build_text_encoder
from models.tokenizer import to_unit_range

KEYPOINT_GRID = 16  # resolution of the feature map the spatial softmax reads


class SpatialSoftmax(nn.Module):
    """[B, K, H, W] -> [B, 2K]: the softmax-weighted mean (x, y) in [-1, 1] of each channel."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, k, h, w = x.shape
        attn = F.softmax(x.flatten(2), dim=-1).view(b, k, h, w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device)
        return torch.cat([(attn.sum(2) * xs).sum(-1), (attn.sum(3) * ys).sum(-1)], dim=-1)


class KeypointEncoder(nn.Module):
    """One view, [B, 3, H, W] in [-1, 1] -> keypoint coordinates and pooled features."""

    def __init__(self, image_side: int, channels: int, keypoints: int) -> None:
        super().__init__()
        downs = max(0, int(math.log2(image_side // KEYPOINT_GRID)))
        layers: list[nn.Module] = [conv_unit(3, channels, 2 if downs else 1)]
        c = channels
        for _ in range(1, downs):
            layers += [conv_unit(c, 2 * c, 2)]
            c *= 2
        layers += [conv_unit(c, c, 1)]
        self.net = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(c, keypoints, 1)
        self.softmax = SpatialSoftmax()
        self.out_dim = 2 * keypoints + c

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = self.net(image)
        return torch.cat([self.softmax(self.keypoints(x)), x.mean((2, 3))], dim=-1)


class ConvBCPolicy(nn.Module):
    """Same calling convention as `ArpsPolicy` (compute_loss, predict_chunk, context_features,
    inference_state_dict, export_inference), so training, checkpoints, evaluation and the
    sensitivity analysis serve both."""

    def __init__(self, cfg: PolicyConfig, inference_only: bool = False) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.text_encoder = build_text_encoder(cfg.text_encoder, cfg.text_dim)
        self.encoders = (
            None
            if cfg.blind
            else nn.ModuleList(
                KeypointEncoder(cfg.image_size, cfg.stem_channels, cfg.bc_keypoints)
                for _ in range(2)
            )
        )
        image_dim = 0 if self.encoders is None else sum(e.out_dim for e in self.encoders)
        width = cfg.bc_hidden
        self.text_in = nn.Linear(cfg.text_dim, 64)
        self.mlp = nn.Sequential(
            nn.Linear(image_dim + cfg.proprio_dim + 64, width),
            nn.GELU(),
            nn.Linear(width, width),
            nn.GELU(),
            nn.Linear(width, cfg.chunk * cfg.action_dim),
        )

    @property
    def device(self) -> torch.device:
        return self.text_in.weight.device

    def _image_features(self, frames: torch.Tensor) -> torch.Tensor | None:
        if self.encoders is None:
            return None
        x = to_unit_range(frames.to(self.device)).permute(0, 1, 4, 2, 3)
        return torch.cat([enc(x[:, v]) for v, enc in enumerate(self.encoders)], dim=-1)

    def _chunk(
        self, frames: torch.Tensor, proprio: torch.Tensor, instructions: Sequence[str]
    ) -> torch.Tensor:
        text = self.text_in(self.text_encoder(list(instructions)).to(self.device))
        parts = [proprio.to(self.device), text]
        image = self._image_features(frames)
        if image is not None:
            parts.insert(0, image)
        out = self.mlp(torch.cat(parts, dim=-1))
        return out.view(-1, self.cfg.chunk, self.cfg.action_dim)

    def compute_loss(
        self, batch: dict, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """MSE of the normalised chunk over its real (unpadded) steps."""
        pred = self._chunk(batch["frames"][:, 0], batch["proprio"], batch["instruction"])
        err = (pred - batch["actions"].to(self.device)).square().mean(-1)
        keep = (~batch["action_pad"].to(self.device)).float()
        action = (err * keep).sum() / keep.sum().clamp_min(1.0)
        return {"action": action, "loss": self.cfg.lambda_act * action}

    @torch.no_grad()
    def predict_chunk(
        self,
        frames: torch.Tensor,
        proprio: torch.Tensor,
        instructions: Sequence[str],
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        timer: object | None = None,
    ) -> torch.Tensor:
        """Normalised chunk [B, chunk, A]; deterministic (noise and generator are ignored)."""
        return self._chunk(frames, proprio, instructions).clamp(-1.0, 1.0)

    @torch.no_grad()
    def context_features(
        self, frames: torch.Tensor, proprio: torch.Tensor, instructions: Sequence[str]
    ) -> torch.Tensor | None:
        """The pooled image features the MLP reads (None for the blind control)."""
        return self._image_features(frames)

    def inference_state_dict(self) -> dict[str, torch.Tensor]:
        return self.state_dict()

    def export_inference(self) -> ConvBCPolicy:
        model = ConvBCPolicy(self.cfg, inference_only=True).to(self.device)
        model.load_state_dict(self.state_dict(), strict=True)
        return model.eval()
