"""The action expert: flow matching over the action chunk. Its context (instruction, proprio and
the interface's features — Z_t for ARPS — each projected once) is the keys / values of every
block's cross-attention, computed once per chunk and reused by every denoising step."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from models import flow
from models.blocks import KV, CrossBlock, TimeEmbedding
from models.config import PolicyConfig


class ActionExpert(nn.Module):
    def __init__(self, cfg: PolicyConfig, feature_width: int) -> None:
        super().__init__()
        self.cfg = cfg
        aw = cfg.action_width
        self.text_in = nn.Linear(cfg.text_dim, aw)
        self.proprio_in = nn.Linear(cfg.proprio_dim, aw)
        self.feature_in = nn.Linear(feature_width, aw)
        self.type_embed = nn.Parameter(torch.randn(3, aw) * 0.02)  # text, proprio, features
        self.action_in = nn.Linear(cfg.action_dim, aw)
        self.step_pos = nn.Parameter(torch.randn(cfg.chunk, aw) * 0.02)
        self.time = TimeEmbedding(aw)
        # pi0-style fusion of the noisy action and the flow time.
        self.fuse = nn.Sequential(nn.Linear(2 * aw, aw), nn.SiLU(), nn.Linear(aw, aw))
        self.blocks = nn.ModuleList(
            CrossBlock(aw, aw, aw // cfg.head_dim, cfg.mlp_ratio) for _ in range(cfg.action_layers)
        )
        self.out_norm = nn.LayerNorm(aw)
        self.out = nn.Linear(aw, cfg.action_dim)

    def context(
        self, text: torch.Tensor, proprio: torch.Tensor, features: torch.Tensor
    ) -> list[KV]:
        """Projects [instruction, proprio, features] once into every block's keys and values."""
        ctx = torch.cat(
            [
                (self.text_in(text) + self.type_embed[0])[:, None],
                (self.proprio_in(proprio) + self.type_embed[1])[:, None],
                self.feature_in(features) + self.type_embed[2],
            ],
            dim=1,
        )
        return [block.context_kv(ctx) for block in self.blocks]

    def velocity(self, noisy: torch.Tensor, t: torch.Tensor, kvs: list[KV]) -> torch.Tensor:
        """noisy chunk [B, chunk, A], flow time [B] -> predicted velocity [B, chunk, A]."""
        a = self.action_in(noisy) + self.step_pos
        tt = self.time(t)[:, None].expand(-1, a.shape[1], -1)
        x = self.fuse(torch.cat([a, tt], dim=-1))
        for block, kv in zip(self.blocks, kvs, strict=True):
            x = block(x, kv=kv)
        return self.out(self.out_norm(x))

    def loss(
        self,
        actions: torch.Tensor,
        pad: torch.Tensor,
        kvs: list[KV],
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss over the real (unpadded) steps of the chunk."""
        b = actions.shape[0]
        t = flow.sample_times(b, self.cfg.time_shift, generator).to(actions.device)
        noise = torch.randn(actions.shape, generator=generator).to(actions.device)
        pred = self.velocity(flow.noisy_sample(actions, noise, t), t, kvs)
        err = F.mse_loss(pred, flow.velocity_target(actions, noise), reduction="none").mean(-1)
        keep = (~pad).float()
        return (err * keep).sum() / keep.sum().clamp_min(1.0)

    @torch.no_grad()
    def sample(self, kvs: list[KV], noise: torch.Tensor) -> torch.Tensor:
        """Denoises `noise` [B, chunk, A] with the configured Euler steps and shift."""
        return flow.euler_sample(
            lambda x, t: self.velocity(x, t, kvs), noise, self.cfg.flow_steps, self.cfg.time_shift
        )
