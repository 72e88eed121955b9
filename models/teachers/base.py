"""The one teacher interface: frames of one camera in, an 8 x 8 grid of D-wide features out.

The report's field has P = 128 positions: each camera's tokens are pooled to 8 rows x 8 columns
and the two cameras are laid side by side (third-person columns 0-7, wrist columns 8-15). An
adapter only sees one camera at a time; `two_view_layout` builds the 128-position field.
"""

from __future__ import annotations

import hashlib
import os
from abc import ABC, abstractmethod
from pathlib import Path

import torch
import torch.nn.functional as F

from bench.core.vocabulary import VIEWS

GRID = 8  # rows and columns of one camera's region
NUM_POSITIONS = GRID * GRID * len(VIEWS)  # 128
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_WEIGHT_SUFFIXES = {".json", ".safetensors", ".bin", ".pt", ".pth"}  # what a fingerprint covers
_HASH_CONTENT_BELOW = 64 * 2**20  # files up to this size are hashed by content


class MissingWeightsError(FileNotFoundError):
    """A teacher's weights or package are not on this machine; the message says what to place
    where."""


class TeacherAdapter(ABC):
    """A frozen encoder serving fields.

    Attributes:
        name: registry name, e.g. ``vjepa2`` or ``jepa-mini``.
        dim: width D of the field.
        frame_wise: True when the model encodes each frame alone (image models). The field of a
            4-frame clip is then the mean of its frames' grids, so each frame is encoded once.
            False when the model sees the whole clip (video models, multi-view geometry).
    """

    name: str
    dim: int
    frame_wise: bool

    @abstractmethod
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 [B, F, H, W, 3] clips of one camera -> float32 [B, GRID, GRID, D], the tokens
        averaged over (tubelet) time and pooled to the grid."""

    def to(self, device: torch.device | str) -> TeacherAdapter:
        """Moves the model; returns self."""
        for module in self.modules():
            module.to(device)
        return self

    def modules(self) -> list[torch.nn.Module]:
        """The torch modules this adapter runs (moved by `to`)."""
        return []

    @property
    def device(self) -> torch.device:
        for module in self.modules():
            for param in module.parameters():
                return param.device
        return torch.device("cpu")


def to_float_images(
    frames: torch.Tensor,
    size: int | tuple[int, int],
    mean: tuple[float, float, float] | None = IMAGENET_MEAN,
    std: tuple[float, float, float] | None = IMAGENET_STD,
) -> torch.Tensor:
    """uint8 [..., H, W, 3] -> float32 [..., 3, h, w] resized (antialiased) and normalised.

    With mean/std None the images stay in [0, 1] (what VGGT expects).
    """
    lead = frames.shape[:-3]
    x = frames.reshape(-1, *frames.shape[-3:]).permute(0, 3, 1, 2).float().div_(255.0)
    size = (size, size) if isinstance(size, int) else size
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    if mean is not None and std is not None:
        m = torch.tensor(mean, device=x.device).view(1, 3, 1, 1)
        s = torch.tensor(std, device=x.device).view(1, 3, 1, 1)
        x = (x - m) / s
    return x.reshape(*lead, 3, *size)


def pool_tokens(tokens: torch.Tensor) -> torch.Tensor:
    """float [B, t, h, w, D] patch tokens -> [B, GRID, GRID, D]: mean over time, then average
    pooling of the h x w patch grid to GRID x GRID (exact block means when h, w divide by 8)."""
    x = tokens.float().mean(dim=1).permute(0, 3, 1, 2)  # [B, D, h, w]
    x = F.adaptive_avg_pool2d(x, GRID)
    return x.permute(0, 2, 3, 1).contiguous()


def two_view_layout(third_person: torch.Tensor, wrist: torch.Tensor) -> torch.Tensor:
    """Two [B, GRID, GRID, D] grids -> [B, 128, D]: rows of 16 columns, third-person in columns
    0-7 and wrist in 8-15, flattened row-major (position = row * 16 + column)."""
    both = torch.cat([third_person, wrist], dim=2)  # [B, 8, 16, D]
    return both.reshape(both.shape[0], NUM_POSITIONS, both.shape[-1])


def weights_fingerprint(directory: str | Path) -> str:
    """A short hash naming the weights in a directory, cheap enough to check at every cache open.

    Files that are links into the Hugging Face cache are named by their blob (the content hash);
    small files are hashed; large plain files count by name, size and modification time.
    """
    digest = hashlib.sha256()
    root = Path(directory)
    for path in sorted(p for p in root.iterdir() if p.suffix in _WEIGHT_SUFFIXES):
        digest.update(path.name.encode())
        if path.is_symlink():
            digest.update(Path(os.readlink(path)).name.encode())
        elif path.stat().st_size <= _HASH_CONTENT_BELOW:
            digest.update(hashlib.sha256(path.read_bytes()).digest())
        else:
            stat = path.stat()
            digest.update(f"{stat.st_size}:{stat.st_mtime_ns}".encode())
    return digest.hexdigest()[:16]
