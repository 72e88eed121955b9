"""The video expert: a transformer over [instruction | current latent | future latents] trained by
flow matching to denoise the future latent times.

The first-frame-causal mask lets the instruction token and the current latent tokens attend only
to each other, so the current tokens' hidden states never depend on the future latents. At
inference the future tokens are therefore simply omitted, and only layers 1..l run.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from models.blocks import SelfBlock, TimeEmbedding
from models.config import GRID_COLS_PER_VIEW, NUM_LATENT_TIMES, TOKENS_PER_TIME, PolicyConfig
from models.stem import ConvStem

TEXT_TOKENS = 1
PREFIX = TEXT_TOKENS + TOKENS_PER_TIME  # tokens of the clean first frame: instruction + current


def grid_code(width: int) -> torch.Tensor:
    """[128, width] 2-D sin-cos code (MAE-style) of each token's row and column in the 8 x 16
    grid of both views, half the channels per axis, unit RMS."""
    rows = torch.arange(TOKENS_PER_TIME) // (2 * GRID_COLS_PER_VIEW)
    cols = torch.arange(TOKENS_PER_TIME) % (2 * GRID_COLS_PER_VIEW)
    half = width // 2
    out = []
    for coord, n in ((rows, half), (cols, width - half)):
        freqs = 1.0 / (16.0 ** (torch.arange(n // 2) / max(1, n // 2)))
        angle = coord.float()[:, None] * freqs[None] * (math.pi / 2)
        code = torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
        out.append(F.pad(code, (0, n - code.shape[1])))
    code = torch.cat(out, dim=-1)
    return code / code.square().mean().sqrt()


class VideoExpert(nn.Module):
    """With `inference_only`, only the first `cfg.feature_layer` blocks and nothing of the video
    loss are built."""

    def __init__(self, cfg: PolicyConfig, inference_only: bool = False) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.latent_in = nn.Linear(cfg.latent_dim, w)
        self.stem = ConvStem(w, cfg.image_size, cfg.stem_channels) if cfg.stem == "conv" else None
        self.text_in = nn.Linear(cfg.text_dim, w)
        # Where a token sits must be as legible as what it shows: a fixed 2-D sin-cos code of
        # its (row, column) in the 8 x 16 grid at unit scale, plus a learned correction. With the
        # learned part alone (initialised at 0.02 beside content of scale ~1) attention could
        # read *whether* the cube is seen long before it could read *where*.
        self.register_buffer("grid_code", grid_code(w), persistent=False)
        self.pos = nn.Parameter(torch.randn(TOKENS_PER_TIME, w) * 0.02)
        self.time_slot = nn.Parameter(torch.randn(NUM_LATENT_TIMES, w) * 0.02)
        depth = cfg.feature_layer if inference_only else cfg.video_layers
        self.blocks = nn.ModuleList(
            SelfBlock(w, w // cfg.head_dim, cfg.mlp_ratio) for _ in range(depth)
        )
        if not inference_only:
            self.flow_time = TimeEmbedding(w)
            self.out_norm = nn.LayerNorm(w)
            self.out_proj = nn.Linear(w, cfg.latent_dim)

    def _prefix(
        self, current: torch.Tensor, text: torch.Tensor, image: torch.Tensor
    ) -> torch.Tensor:
        tokens = self.latent_in(current) + self.grid_code + self.pos + self.time_slot[0]
        if self.stem is not None:
            tokens = tokens + self.stem(image)
        return torch.cat([self.text_in(text)[:, None], tokens], dim=1)

    def encode_current(
        self, current: torch.Tensor, text: torch.Tensor, layers: int, image: torch.Tensor
    ) -> torch.Tensor:
        """Hidden states of the current tokens after `layers` blocks, running nothing else.
        current: latents [B, 128, C]; image: the same frame, float [B, 2, H, W, 3] in [-1, 1]
        (read by the conv stem); text: [B, text_dim] -> [B, 128, width]."""
        if not 1 <= layers <= len(self.blocks):
            raise ValueError(f"layers: expected 1..{len(self.blocks)}, got {layers}")
        x = self._prefix(current, text, image)
        for block in self.blocks[:layers]:
            x = block(x)
        return x[:, TEXT_TOKENS:]

    def forward_train(
        self,
        current: torch.Tensor,
        future_noisy: torch.Tensor,
        flow_t: torch.Tensor,
        text: torch.Tensor,
        capture_layer: int,
        image: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Full-depth pass over the whole clip.

        Args:
            current: clean current latent [B, 128, C].
            image: the current frame, float [B, 2, H, W, 3] in [-1, 1] (for the conv stem).
            future_noisy: noised future latents [B, 2 * 128, C] (h=1 then h=2).
            flow_t: flow time of each sample [B].
            text: instruction embedding [B, text_dim].
            capture_layer: 1-based layer whose current-token hidden states are returned.

        Returns:
            (H_t at `capture_layer` [B, 128, width], predicted velocity of the future [B, 256, C]).
        """
        b = current.shape[0]
        slots = self.time_slot[1:].repeat_interleave(TOKENS_PER_TIME, dim=0)
        future = self.latent_in(future_noisy) + (self.grid_code + self.pos).repeat(2, 1) + slots
        future = future + self.flow_time(flow_t)[:, None]
        x = torch.cat([self._prefix(current, text, image), future], dim=1)
        captured = None
        for index, block in enumerate(self.blocks, start=1):
            x = block(x, prefix=PREFIX)  # the first-frame-causal mask
            if index == capture_layer:
                captured = x[:, TEXT_TOKENS:PREFIX]
        assert captured is not None and captured.shape[0] == b
        return captured, self.out_proj(self.out_norm(x[:, PREFIX:]))
