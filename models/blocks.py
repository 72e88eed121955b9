"""Pre-norm transformer blocks on `F.scaled_dot_product_attention` (several times faster on CPU
than `nn.TransformerEncoder` at these sizes)."""

from __future__ import annotations

import contextvars
import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

KV = tuple[torch.Tensor, torch.Tensor]

_FP32_ATTENTION = contextvars.ContextVar("fp32_attention", default=False)


@contextmanager
def fp32_attention() -> Iterator[None]:
    """Inside a bf16 autocast region, attention runs in fp32: on CPUs whose bf16 attention
    kernel is slower than the fp32 one (bench.training.precision measures it)."""
    token = _FP32_ATTENTION.set(True)
    try:
        yield
    finally:
        _FP32_ATTENTION.reset(token)


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """`F.scaled_dot_product_attention`, in fp32 under `fp32_attention` while autocast is on."""
    if _FP32_ATTENTION.get() and torch.is_autocast_enabled(q.device.type):
        with torch.autocast(q.device.type, enabled=False):
            return F.scaled_dot_product_attention(q.float(), k.float(), v.float())
    return F.scaled_dot_product_attention(q, k, v)


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, N, D] -> [B, heads, N, D / heads]."""
    b, n, d = x.shape
    return x.view(b, n, heads, d // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    b, h, n, dh = x.shape
    return x.transpose(1, 2).reshape(b, n, h * dh)


class SelfAttention(nn.Module):
    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, prefix: int | None = None) -> torch.Tensor:
        """With `prefix`, the first `prefix` tokens attend only to each other and the rest attend
        to everything (the first-frame-causal mask), computed as two unmasked attentions, which
        is exact and faster on CPU than a boolean mask."""
        q, k, v = (split_heads(part, self.heads) for part in self.qkv(x).chunk(3, dim=-1))
        if prefix is None or prefix >= x.shape[1]:
            out = attention(q, k, v)
        else:
            head = attention(q[:, :, :prefix], k[:, :, :prefix], v[:, :, :prefix])
            tail = attention(q[:, :, prefix:], k, v)
            out = torch.cat([head, tail], dim=2)
        return self.out(merge_heads(out))


class CrossAttention(nn.Module):
    """Queries from x, keys and values from a context of another width."""

    def __init__(self, width: int, context_width: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(context_width, 2 * width)
        self.out = nn.Linear(width, width)

    def keys_values(self, context: torch.Tensor) -> KV:
        """Projects the context once; reusable across calls (e.g. every denoising step)."""
        k, v = self.kv(context).chunk(2, dim=-1)
        return split_heads(k, self.heads), split_heads(v, self.heads)

    def forward(self, x: torch.Tensor, kv: KV) -> torch.Tensor:
        q = split_heads(self.q(x), self.heads)
        return self.out(merge_heads(attention(q, *kv)))


class MLP(nn.Sequential):
    def __init__(self, width: int, ratio: float) -> None:
        hidden = round(ratio * width)
        super().__init__(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width))


class SelfBlock(nn.Module):
    """Self-attention then MLP (the video expert's block)."""

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = SelfAttention(width, heads)
        self.mlp = MLP(width, mlp_ratio)

    def forward(self, x: torch.Tensor, prefix: int | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), prefix)
        return x + self.mlp(self.norm2(x))


class CrossBlock(nn.Module):
    """Unmasked self-attention, cross-attention to a context, then MLP (the state predictor's,
    the decoding heads' and the action expert's block)."""

    def __init__(
        self, width: int, context_width: int, heads: int, mlp_ratio: float, self_attn: bool = True
    ) -> None:
        super().__init__()
        self.self_attn = SelfAttention(width, heads) if self_attn else None
        self.norm_self = nn.LayerNorm(width) if self_attn else None
        self.norm_cross = nn.LayerNorm(width)
        self.norm_context = nn.LayerNorm(context_width)
        self.cross = CrossAttention(width, context_width, heads)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp = MLP(width, mlp_ratio)

    def context_kv(self, context: torch.Tensor) -> KV:
        return self.cross.keys_values(self.norm_context(context))

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, kv: KV | None = None
    ) -> torch.Tensor:
        """Give either the context or its precomputed `context_kv`."""
        if self.self_attn is not None:
            x = x + self.self_attn(self.norm_self(x))
        x = x + self.cross(self.norm_cross(x), kv if kv is not None else self.context_kv(context))
        return x + self.mlp(self.norm_mlp(x))


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal embedding of flow times t in [0, 1] (scaled to [0, 1000] like DiT)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device) / half)
    args = 1000.0 * t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimeEmbedding(nn.Module):
    """Flow time -> width, through a sinusoidal code and a small MLP."""

    def __init__(self, width: int, code_dim: int = 64) -> None:
        super().__init__()
        self.code_dim = code_dim
        self.mlp = nn.Sequential(nn.Linear(code_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_embedding(t, self.code_dim))
