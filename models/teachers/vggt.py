"""VGGT through its official package `vggt` (imported only when used).

VGGT attends across the frames it is given, so the 4-frame clip goes in as one multi-view set.
The aggregator's last block yields, per frame, camera and register tokens followed by patch tokens
of width 2 x 1024 (frame attention | global attention); the field keeps the patch tokens of the
global-attention half (the model width, 1024, as in the report), averaged over the clip's frames.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from models.teachers.base import MissingWeightsError, TeacherAdapter, pool_tokens, to_float_images

REPO_ID = "facebook/VGGT-1B"
ENV_VAR = "ARPS_VGGT_WEIGHTS"
IMAGE_SIZE = 518  # VGGT's training resolution; 518 / 14 = 37 patches a side


def import_vggt():
    """The `VGGT` class, or a MissingWeightsError saying how to install the package."""
    try:
        from vggt.models.vggt import VGGT
    except ImportError as err:
        raise MissingWeightsError(
            "the vggt teacher needs the official `vggt` package (facebookresearch/vggt, not on "
            "PyPI): install it from its source repository into this environment, then place the "
            f"{REPO_ID} checkpoint (config.json + model.safetensors, or model.pt) in a directory "
            f"and pass --weights DIR or set {ENV_VAR}=DIR"
        ) from err
    return VGGT


class VGGTAdapter(TeacherAdapter):
    """VGGT aggregator tokens of a clip, pooled over frames and to 8 x 8."""

    frame_wise = False

    def __init__(self, model: torch.nn.Module, image_size: int = IMAGE_SIZE, name: str = "vggt"):
        self.model, self.name, self.image_size = model.eval(), name, image_size
        aggregator = model.aggregator
        self.patch = getattr(aggregator, "patch_size", 14)
        self.grid = image_size // self.patch
        special = getattr(aggregator, "camera_token", None)
        special = special if special is not None else aggregator.pose_token  # older releases
        self.dim = special.shape[-1]

    def modules(self) -> list[torch.nn.Module]:
        return [self.model]

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        batch, num_frames = frames.shape[:2]
        x = to_float_images(frames.to(self.device), self.image_size, mean=None, std=None)
        outputs = self.model.aggregator(x)  # (tokens per block, ..., index of the first patch)
        tokens_list, patch_start = outputs[0], outputs[-1]
        last = tokens_list[-1][:, :, patch_start:, -self.dim :]  # global-attention half
        return pool_tokens(last.reshape(batch, num_frames, self.grid, self.grid, self.dim))


def resolve_weights(weights: str | Path | None = None) -> Path:
    """The local directory holding the checkpoint (given, $ARPS_VGGT_WEIGHTS, or the cached
    snapshot of the default repo); the package is checked first, as nothing runs without it."""
    import_vggt()
    source = str(weights or os.environ.get(ENV_VAR) or REPO_ID)
    path = Path(source).expanduser()
    if path.is_dir():
        return path
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(source, local_files_only=True))
    except Exception as err:  # any failure here means the files are not on this machine
        raise MissingWeightsError(
            f"VGGT weights not found ({source}). Put config.json + model.safetensors (or "
            f"model.pt) of {REPO_ID} in a directory and pass --weights DIR or set {ENV_VAR}=DIR, "
            "or place the checkpoint in the Hugging Face cache; nothing is downloaded at run time"
        ) from err


def load_vggt(weights: str | Path | None = None) -> VGGTAdapter:
    """VGGT from a local directory or the Hugging Face cache, without network access."""
    vggt_class = import_vggt()
    path = resolve_weights(weights)
    if (Path(path) / "model.pt").is_file():
        model = vggt_class()
        model.load_state_dict(torch.load(Path(path) / "model.pt", map_location="cpu"))
    else:
        model = vggt_class.from_pretrained(str(path), local_files_only=True)
    return VGGTAdapter(model)
