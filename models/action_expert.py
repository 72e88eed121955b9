"""The action expert: flow matching over the action chunk. The interface's features (Z_t for ARPS)
are the keys / values of every block's cross-attention, computed once per chunk and reused by
every denoising step.

Instruction and proprio enter in one of two ways (`PolicyConfig.action_conditioning`):
- `global` (default): their embeddings are fused into every action token with the flow time, so
  the cross-attention context holds the visual features only;
- `tokens`: they are two more context tokens beside the features. Then one very informative
  proprio token competes in every softmax with the visual tokens; early in training the action
  expert learns to attend to it, the features' attention weights and with them their gradients
  fade, and the policy ends up blind (docs/models.md, "Why the policies were blind")."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from models import flow
from models.blocks import KV, CrossBlock, TimeEmbedding
from models.config import PolicyConfig


@dataclass
class Context:
    """What the denoiser reads at every step: per-block keys / values of the features, and the
    fused instruction + proprio embedding when conditioning is global."""

    kvs: list[KV]
    cond: torch.Tensor | None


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
        # Each action token must know which step of the chunk it is from the first update: a
        # unit-scale code of the step index (learned, like the video expert's grid correction).
        self.step_pos = nn.Parameter(torch.randn(cfg.chunk, aw))
        self.time = TimeEmbedding(aw)
        # pi0-style fusion of the noisy action and the flow time.
        self.global_cond = cfg.action_conditioning == "global"
        fused = 3 * aw if self.global_cond else 2 * aw
        self.fuse = nn.Sequential(nn.Linear(fused, aw), nn.SiLU(), nn.Linear(aw, aw))
        self.blocks = nn.ModuleList(
            CrossBlock(aw, aw, aw // cfg.head_dim, cfg.mlp_ratio) for _ in range(cfg.action_layers)
        )
        self.out_norm = nn.LayerNorm(aw)
        self.out = nn.Linear(aw, cfg.action_dim)
        if cfg.action_out_init == "zero":
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def context(self, text: torch.Tensor, proprio: torch.Tensor, features: torch.Tensor) -> Context:
        """Projects the context once: every block's keys and values, and (global conditioning)
        the instruction + proprio embedding fused into every action token."""
        feats = self.feature_in(features) + self.type_embed[2]
        cond = self.text_in(text) + self.proprio_in(proprio)
        if self.global_cond:
            return Context([block.context_kv(feats) for block in self.blocks], cond)
        ctx = torch.cat(
            [
                (self.text_in(text) + self.type_embed[0])[:, None],
                (self.proprio_in(proprio) + self.type_embed[1])[:, None],
                feats,
            ],
            dim=1,
        )
        return Context([block.context_kv(ctx) for block in self.blocks], None)

    def predict(self, noisy: torch.Tensor, t: torch.Tensor, ctx: Context) -> torch.Tensor:
        """noisy chunk [B, chunk, A], flow time [B] -> the network output [B, chunk, A]: the
        clean chunk or the velocity, by `cfg.flow_prediction`."""
        a = self.action_in(noisy) + self.step_pos
        parts = [a, self.time(t)[:, None].expand(-1, a.shape[1], -1)]
        if ctx.cond is not None:
            parts.append(ctx.cond[:, None].expand(-1, a.shape[1], -1))
        x = self.fuse(torch.cat(parts, dim=-1))
        for block, kv in zip(self.blocks, ctx.kvs, strict=True):
            x = block(x, kv=kv)
        return self.out(self.out_norm(x))

    def loss(
        self,
        actions: torch.Tensor,
        pad: torch.Tensor,
        ctx: Context,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss over the real (unpadded) steps of the chunk."""
        b = actions.shape[0]
        t = flow.sample_times(b, self.cfg.time_shift, generator).to(actions.device)
        noise = torch.randn(actions.shape, generator=generator).to(actions.device)
        pred = self.predict(flow.noisy_sample(actions, noise, t), t, ctx)
        target = flow.training_target(actions, noise, self.cfg.flow_prediction)
        err = F.mse_loss(pred, target, reduction="none").mean(-1)
        keep = (~pad).float()
        return (err * keep).sum() / keep.sum().clamp_min(1.0)

    @torch.no_grad()
    def sample(self, ctx: Context, noise: torch.Tensor) -> torch.Tensor:
        """Denoises `noise` [B, chunk, A] with the configured Euler steps and shift."""
        kind = self.cfg.flow_prediction
        return flow.euler_sample(
            lambda x, t: flow.to_velocity(self.predict(x, t, ctx), x, t, kind),
            noise,
            self.cfg.flow_steps,
            self.cfg.time_shift,
        )
