"""Decoding heads (training only): per horizon h, an absolute head D_abs,h predicting T_{t+h} and a
temporal-difference head D_delta,h predicting T_{t+h} - T_t, each with its own learned position
queries (one per teacher position) cross-attending to its memory (Z_t^(h) for ARPS, dense H_t^l
for JEPA-dense), projected to the teacher width. None of this is in the inference model."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from models.blocks import CrossBlock
from models.config import TOKENS_PER_TIME, PolicyConfig


class DecodingHead(nn.Module):
    def __init__(self, cfg: PolicyConfig, memory_width: int) -> None:
        super().__init__()
        self.positions = nn.Parameter(torch.randn(TOKENS_PER_TIME, cfg.head_width) * 0.02)
        self.block = CrossBlock(
            cfg.head_width,
            memory_width,
            cfg.head_width // cfg.head_dim,
            cfg.mlp_ratio,
            self_attn=False,
        )
        self.norm = nn.LayerNorm(cfg.head_width)
        self.proj = nn.Linear(cfg.head_width, cfg.teacher_dim)

    def forward(self, memory: torch.Tensor) -> torch.Tensor:
        """memory [B, N, memory_width] -> predicted teacher field [B, 128, D]."""
        x = self.block(self.positions.expand(memory.shape[0], -1, -1), context=memory)
        return self.proj(self.norm(x))


class DecodingHeads(nn.Module):
    """One head per (horizon, term), term in `cfg.state_terms`; keys look like `h1_abs`."""

    def __init__(self, cfg: PolicyConfig, memory_width: int) -> None:
        super().__init__()
        if cfg.teacher_dim <= 0:
            raise ValueError("teacher_dim: the decoding heads need the teacher width (> 0)")
        self.terms = cfg.state_terms
        self.heads = nn.ModuleDict(
            {
                f"h{h}_{term}": DecodingHead(cfg, memory_width)
                for h in cfg.horizons
                for term in self.terms
            }
        )

    def forward(self, memories: dict[int, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {key: head(memories[int(key[1])]) for key, head in self.heads.items()}


def rep_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """l_rep = 1 - cos + SmoothL1 (beta = 1) per teacher position, averaged over positions and
    samples. pred, target: [B, 128, D]."""
    cos = F.cosine_similarity(pred, target, dim=-1, eps=1e-6)
    smooth = F.smooth_l1_loss(pred, target, beta=1.0, reduction="none").mean(dim=-1)
    return (1.0 - cos + smooth).mean()


def state_targets(teacher: torch.Tensor, horizon: int) -> dict[str, torch.Tensor]:
    """teacher: (T_t, T_{t+1}, T_{t+2}) [B, 3, 128, D] -> detached targets of horizon h."""
    teacher = teacher.detach()
    return {"abs": teacher[:, horizon], "delta": teacher[:, horizon] - teacher[:, 0]}
