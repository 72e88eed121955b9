"""The state predictor G_psi: M learnable queries, split evenly over the supervised horizons and
tagged with a horizon embedding, read H_t^l through blocks of (unmasked self-attention over all M
state tokens, cross-attention to H_t^l, MLP)."""

from __future__ import annotations

import torch
from torch import nn

from models.blocks import CrossBlock
from models.config import NUM_LATENT_TIMES, PolicyConfig


class StatePredictor(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.horizons = cfg.horizons
        self.per_horizon = cfg.num_state_tokens // len(cfg.horizons)
        sw = cfg.state_width
        # Unit scale, like the horizon embedding they are added to: at 0.02 the M queries of a
        # horizon start as near-copies of e_h, attend identically and stay near-identical, so
        # Z_t begins as one pooled vector per horizon instead of M distinct reads of H_t.
        self.queries = nn.Parameter(torch.randn(cfg.num_state_tokens, sw))
        self.horizon_embed = nn.Embedding(NUM_LATENT_TIMES, sw)  # e_h for h in {0, 1, 2}
        self.register_buffer(
            "query_horizon",
            torch.tensor(cfg.horizons).repeat_interleave(self.per_horizon),
            persistent=False,
        )
        self.blocks = nn.ModuleList(
            CrossBlock(sw, cfg.width, sw // cfg.head_dim, cfg.mlp_ratio)
            for _ in range(cfg.predictor_blocks)
        )
        self.norm = nn.LayerNorm(sw)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features: H_t^l [B, 128, width] -> Z_t [B, M, state_width] (horizon groups in order)."""
        z = (self.queries + self.horizon_embed(self.query_horizon)).expand(
            features.shape[0], -1, -1
        )
        for block in self.blocks:
            z = block(z, context=features)
        return self.norm(z)

    def groups(self, z: torch.Tensor) -> dict[int, torch.Tensor]:
        """Z_t^(h) for every supervised horizon h."""
        return {
            h: part for h, part in zip(self.horizons, z.split(self.per_horizon, dim=1), strict=True)
        }
