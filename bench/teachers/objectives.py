"""The three pretraining objectives of the mini teachers, each its namesake's bias in miniature.

Each objective samples its own batch from a `FrameBank`, returns a scalar loss, updates its EMA
copy when it has one, and names the encoder that is served afterwards.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from bench.data.timeline import teacher_clip_indices
from bench.teachers.bank import FrameBank
from models.teachers.base import IMAGENET_MEAN, IMAGENET_STD
from models.teachers.mini import DepthHead, DinoHead, JepaPredictor, MiniConfig, MiniEncoder


def normalise(x01: torch.Tensor) -> torch.Tensor:
    """[..., 3, S, S] in [0, 1] -> ImageNet-normalised, as `models.teachers.mini.preprocess`."""
    mean = torch.tensor(IMAGENET_MEAN, device=x01.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x01.device).view(3, 1, 1)
    return (x01 - mean) / std


def to_unit(frames: torch.Tensor) -> torch.Tensor:
    """uint8 [..., S, S, 3] -> float [..., 3, S, S] in [0, 1]."""
    return frames.movedim(-1, -3).float() / 255.0


def colour_jitter(x: torch.Tensor, strength: float, gray_p: float) -> torch.Tensor:
    """Per-image brightness, contrast and saturation factors in [1 - s, 1 + s]; some images
    turned grey. x: [B, 3, S, S] in [0, 1]."""
    b = x.shape[0]

    def factor() -> torch.Tensor:
        return (1 + strength * (2 * torch.rand(b, 1, 1, 1, device=x.device) - 1)).to(x.dtype)

    grey = (x * torch.tensor([0.299, 0.587, 0.114], device=x.device).view(1, 3, 1, 1)).sum(
        1, keepdim=True
    )
    x = x * factor()
    x = (x - x.mean((1, 2, 3), keepdim=True)) * factor() + x.mean((1, 2, 3), keepdim=True)
    x = grey + (x - grey) * factor()
    to_grey = torch.rand(b, 1, 1, 1, device=x.device) < gray_p
    return torch.where(to_grey, grey.expand_as(x), x).clamp(0, 1)


def random_resized_crop(x: torch.Tensor, min_area: float) -> torch.Tensor:
    """Crops of area in [min_area, 1] of the image and aspect in [3/4, 4/3], resized back."""
    b = x.shape[0]
    area = min_area + (1 - min_area) * torch.rand(b, device=x.device)
    aspect = torch.exp((torch.rand(b, device=x.device) - 0.5) * 2 * math.log(4 / 3))
    w = torch.sqrt(area * aspect).clamp(max=1.0)
    h = torch.sqrt(area / aspect).clamp(max=1.0)
    cx = (1 - w) * (2 * torch.rand(b, device=x.device) - 1)
    cy = (1 - h) * (2 * torch.rand(b, device=x.device) - 1)
    theta = torch.zeros(b, 2, 3, device=x.device)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = w, cx, h, cy
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, momentum: float) -> None:
    for t, o in zip(target.parameters(), online.parameters(), strict=True):
        t.lerp_(o, 1 - momentum)


def _frozen_copy(module: nn.Module) -> nn.Module:
    twin = copy.deepcopy(module)
    for p in twin.parameters():
        p.requires_grad_(False)
    return twin


class JepaObjective(nn.Module):
    """V-JEPA in miniature: from the visible tokens of a 4-frame clip, predict the EMA target
    encoder's (layer-normed) tokens at the masked ones. Half the batch masks a tube (32 of the
    64 positions through both tubelet times), half masks the later tubelet entirely, so the
    encoder learns to predict the latent of the next frames from the earlier ones."""

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder, self.predictor = MiniEncoder(cfg), JepaPredictor(cfg)
        self.target = _frozen_copy(self.encoder)

    @property
    def served(self) -> nn.Module:
        return self.target

    def sample(self, bank: FrameBank, rng: np.random.Generator, batch: int) -> dict:
        episodes, times = bank.sample(rng, batch)
        view = rng.integers(0, 2, batch)
        clips = [
            bank.views[e][teacher_clip_indices(t), v]
            for e, t, v in zip(episodes, times, view, strict=True)
        ]
        return {"clips": torch.from_numpy(np.stack(clips)), "masks": self._masks(rng, batch)}

    def _masks(self, rng: np.random.Generator, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(keep, target), each long [B, 64]: token indices (time * 64 + position)."""
        cells = self.cfg.grid**2
        keep, target = [], []
        for _ in range(batch):
            if rng.random() < 0.5:  # future: the later tubelet from the earlier one
                keep.append(np.arange(cells))
                target.append(np.arange(cells, 2 * cells))
            else:  # tube: the same positions hidden at both times
                order = rng.permutation(cells)
                hidden, seen = np.sort(order[: cells // 2]), np.sort(order[cells // 2 :])
                keep.append(np.concatenate([seen, seen + cells]))
                target.append(np.concatenate([hidden, hidden + cells]))
        return torch.from_numpy(np.stack(keep)), torch.from_numpy(np.stack(target))

    def loss(self, batch: dict, device: torch.device) -> torch.Tensor:
        x = normalise(to_unit(batch["clips"].to(device)))
        keep, target = (m.to(device) for m in batch["masks"])
        with torch.no_grad():
            _, goal = self.target(x)
            goal = F.layer_norm(goal, goal.shape[-1:])
            goal = torch.gather(goal, 1, target[..., None].expand(-1, -1, goal.shape[-1]))
        _, context = self.encoder(x, keep=keep)
        return (self.predictor(context, keep, target) - goal).abs().mean()

    def after_step(self, momentum: float) -> None:
        ema_update(self.target, self.encoder, momentum)


class DinoObjective(nn.Module):
    """DINOv2 in miniature: a student matches an EMA teacher's prototype distribution across two
    augmented crops of a frame (DINO, on the CLS token) and at masked patches of the same crop
    (iBOT, on the patch tokens); the teacher's outputs are centred and sharpened."""

    student_temp, teacher_temp, center_momentum = 0.1, 0.04, 0.9

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder, self.cls_head, self.patch_head = (
            MiniEncoder(cfg),
            DinoHead(cfg),
            DinoHead(cfg),
        )
        self.t_encoder = _frozen_copy(self.encoder)
        self.t_cls_head, self.t_patch_head = (
            _frozen_copy(self.cls_head),
            _frozen_copy(self.patch_head),
        )
        self.register_buffer("cls_center", torch.zeros(cfg.prototypes))
        self.register_buffer("patch_center", torch.zeros(cfg.prototypes))

    @property
    def served(self) -> nn.Module:
        return self.t_encoder

    def sample(self, bank: FrameBank, rng: np.random.Generator, batch: int) -> dict:
        episodes, times = bank.sample(rng, batch)
        view = rng.integers(0, 2, batch)
        frames = [bank.views[e][t, v] for e, t, v in zip(episodes, times, view, strict=True)]
        ratio = rng.uniform(0.1, 0.5, (2, batch, 1))
        masks = rng.random((2, batch, self.cfg.grid**2)) < ratio
        return {"frames": torch.from_numpy(np.stack(frames)), "masks": torch.from_numpy(masks)}

    def _teacher_probs(self, logits: torch.Tensor, center: torch.Tensor) -> torch.Tensor:
        return F.softmax((logits - center) / self.teacher_temp, dim=-1)

    def loss(self, batch: dict, device: torch.device) -> torch.Tensor:
        x = to_unit(batch["frames"].to(device))
        crops = [normalise(colour_jitter(random_resized_crop(x, 0.35), 0.4, 0.2)) for _ in "ab"]
        masks = batch["masks"].to(device)
        with torch.no_grad():
            teacher = [self.t_encoder(c[:, None]) for c in crops]
            t_cls = [self.t_cls_head(cls) for cls, _ in teacher]
            t_patch = [self.t_patch_head(tokens) for _, tokens in teacher]
        student = [self.encoder(c[:, None], mask=m) for c, m in zip(crops, masks, strict=True)]
        dino = ibot = 0.0
        for i, (s_cls, s_tokens) in enumerate(student):
            other = t_cls[1 - i]
            log_p = F.log_softmax(self.cls_head(s_cls) / self.student_temp, dim=-1)
            dino = dino - (self._teacher_probs(other, self.cls_center) * log_p).sum(-1).mean()
            log_q = F.log_softmax(self.patch_head(s_tokens) / self.student_temp, dim=-1)
            target = self._teacher_probs(t_patch[i], self.patch_center)
            per_patch = -(target * log_q).sum(-1)
            ibot = ibot + (per_patch * masks[i]).sum() / masks[i].sum().clamp(min=1)
        self._update_centers(torch.cat(t_cls), torch.cat(t_patch).flatten(0, 1))
        return (dino + ibot) / 2

    @torch.no_grad()
    def _update_centers(self, cls_logits: torch.Tensor, patch_logits: torch.Tensor) -> None:
        m = self.center_momentum
        self.cls_center.mul_(m).add_(cls_logits.mean(0), alpha=1 - m)
        self.patch_center.mul_(m).add_(patch_logits.mean(0), alpha=1 - m)

    def after_step(self, momentum: float) -> None:
        ema_update(self.t_encoder, self.encoder, momentum)
        ema_update(self.t_cls_head, self.cls_head, momentum)
        ema_update(self.t_patch_head, self.patch_head, momentum)


class GeomObjective(nn.Module):
    """A geometry teacher in miniature: the encoder's patch tokens regress the simulator's
    third-person depth (log metres, a 32 x 32 map, L1 over valid cells), under mild photometric
    jitter so the tokens carry the scene's shape rather than its colours."""

    def __init__(self, cfg: MiniConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder, self.head = MiniEncoder(cfg), DepthHead(cfg)

    @property
    def served(self) -> nn.Module:
        return self.encoder

    def sample(self, bank: FrameBank, rng: np.random.Generator, batch: int) -> dict:
        episodes, times = bank.sample(rng, batch)
        frames = [bank.views[e][t, 0] for e, t in zip(episodes, times, strict=True)]
        depth = [bank.depth[e][t] for e, t in zip(episodes, times, strict=True)]
        return {
            "frames": torch.from_numpy(np.stack(frames)),
            "depth": torch.from_numpy(np.stack(depth)),
        }

    def loss(self, batch: dict, device: torch.device) -> torch.Tensor:
        x = normalise(colour_jitter(to_unit(batch["frames"].to(device)), 0.3, 0.0))
        depth = batch["depth"].to(device)
        _, tokens = self.encoder(x[:, None])
        valid = torch.isfinite(depth)
        err = (self.head(tokens) - torch.nan_to_num(depth)).abs()
        return (err * valid).sum() / valid.sum().clamp(min=1)

    def after_step(self, momentum: float) -> None:
        """No EMA copy: the trained encoder is served."""


OBJECTIVES = {"jepa": JepaObjective, "dino": DinoObjective, "geom": GeomObjective}
