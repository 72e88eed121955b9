"""Small teachers trained offline on the suite's own demonstrations (see docs/teachers.md).

One ViT encoder, 64 x 64 input and 8 x 8 patches, so its patch grid is already the field's 8 x 8
region. Each mini teacher pairs it with the parts its namesake's pretraining needs:

- ``jepa-mini``: video encoder over the 4-frame clip (tubelets of 2 frames) + a predictor that
  regresses an EMA target encoder's tokens at masked positions (V-JEPA's latent prediction).
- ``dino-mini``: image encoder with a CLS token + a prototype head, trained by self-distillation
  from an EMA teacher across augmentations, on the CLS token and on masked patches (DINOv2's
  DINO + iBOT losses).
- ``geom-mini``: image encoder + a dense depth head, supervised by the simulator's depth.

``jepa-broad`` and ``dino-broad`` are the first two networks pretrained on a broad corpus of other
tasks instead of the demonstrations.

Only the encoder is served; the training parts live here too so that checkpoints load anywhere.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from models.teachers.base import MissingWeightsError, TeacherAdapter, pool_tokens, to_float_images

OBJECTIVES = {
    "jepa-mini": "jepa",
    "dino-mini": "dino",
    "geom-mini": "geom",
    # The same networks and objectives, pretrained on a broad corpus instead of the demos.
    "jepa-broad": "jepa",
    "dino-broad": "dino",
}


@dataclass
class MiniConfig:
    """Shape of a mini teacher (stored in config.json next to the weights).

    Attributes:
        objective: "jepa", "dino" or "geom".
        image_size: square input side in pixels.
        patch: patch side in pixels; image_size / patch must be 8 (the field grid).
        frames: frames per encoder input: 4 (the teacher clip) for video, 1 for image teachers.
        tubelet: frames per token along time.
        dim: token width D (the field width).
        depth: transformer blocks of the encoder.
        heads: attention heads.
        predictor_depth: blocks of the JEPA predictor.
        prototypes: size of the DINO prototype head.
        depth_cells: depth map side predicted per patch (geom), e.g. 4 -> a 32 x 32 depth map.
    """

    objective: str
    image_size: int = 64
    patch: int = 8
    frames: int = 1
    tubelet: int = 1
    dim: int = 64
    depth: int = 4
    heads: int = 4
    predictor_depth: int = 2
    prototypes: int = 256
    depth_cells: int = 4

    @property
    def grid(self) -> int:
        return self.image_size // self.patch

    @property
    def times(self) -> int:
        return self.frames // self.tubelet

    @property
    def num_tokens(self) -> int:
        return self.times * self.grid * self.grid


class Block(nn.Module):
    """Pre-norm transformer block."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).unbind(2)
        att = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)
        )
        x = x + self.proj(att.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class MiniEncoder(nn.Module):
    """ViT over [B, F, 3, S, S] -> (CLS [B, D], tokens [B, N, D] in (time, row, col) order)."""

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        if cfg.grid != 8 or cfg.frames % cfg.tubelet:
            raise ValueError(
                f"image_size / patch must be 8 and frames a multiple of tubelet: {cfg}"
            )
        self.cfg = cfg
        kernel = (cfg.tubelet, cfg.patch, cfg.patch)
        self.patch_embed = nn.Conv3d(3, cfg.dim, kernel_size=kernel, stride=kernel)
        self.pos = nn.Parameter(torch.randn(1, cfg.num_tokens, cfg.dim) * 0.02)
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.dim))
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.dim))
        self.blocks = nn.ModuleList(Block(cfg.dim, cfg.heads) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.dim)

    def forward(
        self,
        x: torch.Tensor,
        keep: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x: float [B, F, 3, S, S]. keep: long [B, K], only these tokens enter (JEPA context).
        mask: bool [B, N], these tokens are replaced by the mask token (iBOT student)."""
        tokens = self.patch_embed(x.transpose(1, 2)).flatten(2).transpose(1, 2)  # [B, N, D]
        if mask is not None:
            tokens = torch.where(mask[..., None], self.mask_token.to(tokens.dtype), tokens)
        tokens = tokens + self.pos
        if keep is not None:
            tokens = torch.gather(tokens, 1, keep[..., None].expand(-1, -1, tokens.shape[-1]))
        h = torch.cat([self.cls.expand(tokens.shape[0], -1, -1), tokens], dim=1)
        for block in self.blocks:
            h = block(h)
        h = self.norm(h)
        return h[:, 0], h[:, 1:]


class JepaPredictor(nn.Module):
    """Predicts the target encoder's tokens at `target` positions from the context tokens."""

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        self.pos = nn.Parameter(torch.randn(1, cfg.num_tokens, cfg.dim) * 0.02)
        self.query = nn.Parameter(torch.zeros(1, 1, cfg.dim))
        self.blocks = nn.ModuleList(Block(cfg.dim, cfg.heads) for _ in range(cfg.predictor_depth))
        self.norm, self.out = nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.dim)

    def forward(self, context: torch.Tensor, keep: torch.Tensor, target: torch.Tensor):
        """context [B, K, D] at positions keep [B, K]; returns [B, M, D] at target [B, M]."""
        dim = context.shape[-1]
        pos = self.pos.expand(context.shape[0], -1, -1)
        ctx = context + torch.gather(pos, 1, keep[..., None].expand(-1, -1, dim))
        queries = self.query + torch.gather(pos, 1, target[..., None].expand(-1, -1, dim))
        h = torch.cat([ctx, queries], dim=1)
        for block in self.blocks:
            h = block(h)
        return self.out(self.norm(h[:, ctx.shape[1] :]))


class DinoHead(nn.Module):
    """MLP -> L2-normalised bottleneck -> cosine scores against K prototypes."""

    def __init__(self, cfg: MiniConfig, bottleneck: int = 64):
        super().__init__()
        hidden = 4 * cfg.dim
        self.mlp = nn.Sequential(
            nn.Linear(cfg.dim, hidden), nn.GELU(), nn.Linear(hidden, bottleneck)
        )
        self.prototypes = nn.Parameter(torch.randn(cfg.prototypes, bottleneck) * 0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = F.normalize(self.mlp(x), dim=-1)
        return z @ F.normalize(self.prototypes, dim=-1).T


class DepthHead(nn.Module):
    """Per patch token, a depth_cells x depth_cells block of log-depth."""

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        self.cfg = cfg
        self.net = nn.Sequential(
            nn.LayerNorm(cfg.dim),
            nn.Linear(cfg.dim, cfg.dim),
            nn.GELU(),
            nn.Linear(cfg.dim, cfg.depth_cells**2),
        )

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens [B, 64, D] -> log-depth [B, 8c, 8c] with c = depth_cells."""
        b, g, c = tokens.shape[0], self.cfg.grid, self.cfg.depth_cells
        cells = self.net(tokens).view(b, g, g, c, c)
        return cells.permute(0, 1, 3, 2, 4).reshape(b, g * c, g * c)


def preprocess(frames: torch.Tensor, cfg: MiniConfig) -> torch.Tensor:
    """uint8 [..., H, W, 3] -> float [..., 3, S, S], ImageNet-normalised."""
    return to_float_images(frames, cfg.image_size)


class MiniTeacherAdapter(TeacherAdapter):
    """Serves a trained mini encoder through the teacher interface."""

    def __init__(self, name: str, cfg: MiniConfig, encoder: MiniEncoder):
        self.name, self.cfg, self.encoder = name, cfg, encoder.eval()
        self.dim, self.frame_wise = cfg.dim, cfg.frames == 1

    def modules(self) -> list[torch.nn.Module]:
        return [self.encoder]

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        batch, num_frames = frames.shape[:2]
        x = preprocess(frames.to(self.device), self.cfg)
        g = self.cfg.grid
        if self.frame_wise:
            _, tokens = self.encoder(x.reshape(batch * num_frames, 1, *x.shape[2:]))
            return pool_tokens(tokens.reshape(batch, num_frames, g, g, self.cfg.dim))
        if num_frames != self.cfg.frames:
            raise ValueError(f"{self.name} encodes clips of {self.cfg.frames} frames")
        _, tokens = self.encoder(x)
        return pool_tokens(tokens.reshape(batch, self.cfg.times, g, g, self.cfg.dim))


def load_mini(directory: Path, name: str, train_command: str) -> MiniTeacherAdapter:
    """Loads a mini teacher saved by `bench.teachers.training.save_mini`; `train_command` goes
    into the error."""
    from safetensors.torch import load_file

    weights, config = directory / "model.safetensors", directory / "config.json"
    if not (weights.is_file() and config.is_file()):
        raise MissingWeightsError(
            f"{name} weights not found: expected {weights} and {config}; "
            f"train them with `{train_command}`"
        )
    meta = json.loads(config.read_text())
    if meta.get("name") != name:
        raise MissingWeightsError(f"{config}: field 'name' is {meta.get('name')!r}, not {name!r}")
    cfg = MiniConfig(**meta["config"])
    encoder = MiniEncoder(cfg)
    encoder.load_state_dict(load_file(str(weights)))
    return MiniTeacherAdapter(name, cfg, encoder)
