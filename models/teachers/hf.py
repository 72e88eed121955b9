"""The published image and video encoders through `transformers` (imported only when used).

DINOv2 encodes each frame alone, so a clip's field is the mean of its frames' pooled patch grids.
V-JEPA2 encodes the 4-frame clip as a video (tubelets of 2 frames); its tokens are averaged over
the tubelet times. Both drop the CLS / register tokens and pool the patch grid to 8 x 8.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch

from models.teachers.base import (
    GRID,
    MissingWeightsError,
    TeacherAdapter,
    pool_tokens,
    to_float_images,
)


@dataclass(frozen=True)
class PretrainedSpec:
    """Where a published teacher's weights are looked for.

    Attributes:
        name: registry name.
        title: the model's usual name, for messages.
        repo_id: Hugging Face repository of the default checkpoint (width 1024, as the report).
        env_var: environment variable that may name a local weights directory or a repo id.
        files: what a weights directory must hold.
    """

    name: str
    title: str
    repo_id: str
    env_var: str
    files: str = "config.json and model.safetensors"


DINOV2 = PretrainedSpec("dinov2", "DINOv2", "facebook/dinov2-large", "ARPS_DINOV2_WEIGHTS")
VJEPA2 = PretrainedSpec(
    "vjepa2", "V-JEPA2", "facebook/vjepa2-vitl-fpc64-256", "ARPS_VJEPA2_WEIGHTS"
)


def import_transformers():
    """The `transformers` module, or a MissingWeightsError saying how to install it."""
    try:
        import transformers
    except ImportError as err:
        raise MissingWeightsError(
            "the DINOv2 and V-JEPA2 teachers need the `transformers` package: "
            "pip install 'arps-bench[hf]' (or pip install transformers)"
        ) from err
    return transformers


def missing_message(spec: PretrainedSpec, looked: str) -> str:
    """The one message that says which files to place where."""
    from huggingface_hub import constants  # ships with transformers

    return (
        f"{spec.title} weights not found ({looked}). Either put the {spec.files} of "
        f"{spec.repo_id} in a directory and pass it with --weights DIR (or set "
        f"{spec.env_var}=DIR), or place the checkpoint in the Hugging Face cache "
        f"({constants.HF_HUB_CACHE}), e.g. with `huggingface-cli download {spec.repo_id}` on a "
        "machine with internet access; nothing is downloaded at run time"
    )


def resolve_weights(spec: PretrainedSpec, weights: str | Path | None = None) -> Path:
    """The local directory holding the weights: `weights`, else $env_var, else the cached
    snapshot of the default repo. A value that is not a directory is read as a repo id."""
    import_transformers()
    source = str(weights or os.environ.get(spec.env_var) or spec.repo_id)
    path = Path(source).expanduser()
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise MissingWeightsError(missing_message(spec, f"{path} has no config.json"))
        return path
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HFValidationError, LocalEntryNotFoundError

    try:
        snapshot = Path(snapshot_download(source, local_files_only=True))
    except (LocalEntryNotFoundError, HFValidationError, OSError) as err:
        is_path = source.startswith(("/", ".", "~")) or source.count("/") > 1
        where = "no such directory" if is_path else "not in the Hugging Face cache"
        raise MissingWeightsError(missing_message(spec, f"{source}: {where}")) from err
    if not (snapshot / "config.json").is_file():
        raise MissingWeightsError(missing_message(spec, f"{snapshot} has no config.json"))
    return snapshot


def load_pretrained(model_class: str, spec: PretrainedSpec, path: Path) -> torch.nn.Module:
    """`transformers.<model_class>.from_pretrained(path)` with no network access."""
    cls = getattr(import_transformers(), model_class)
    try:
        model = cls.from_pretrained(str(path), local_files_only=True)
    except OSError as err:
        raise MissingWeightsError(missing_message(spec, f"{path}: {err}")) from err
    return model.float().eval()  # checkpoints may be stored in bf16; fields are computed in fp32


class Dinov2Adapter(TeacherAdapter):
    """DINOv2 (`Dinov2Model`): last-layer patch tokens of each frame, pooled to 8 x 8."""

    frame_wise = True

    def __init__(self, model: torch.nn.Module, image_size: int = 224, name: str = "dinov2"):
        """image_size: square input side; 224 gives a 16 x 16 patch grid for patch size 14."""
        patch = model.config.patch_size
        if image_size % patch or image_size // patch < GRID:
            raise ValueError(
                f"image_size {image_size} must be a multiple of {patch} >= {8 * patch}"
            )
        self.model, self.name, self.image_size = model.eval(), name, image_size
        self.dim, self.grid = model.config.hidden_size, image_size // patch

    def modules(self) -> list[torch.nn.Module]:
        return [self.model]

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        batch, num_frames = frames.shape[:2]
        x = to_float_images(frames.flatten(0, 1).to(self.device), self.image_size)
        hidden = self.model(pixel_values=x).last_hidden_state
        patches = hidden[:, -self.grid * self.grid :]  # drop CLS (and any register tokens)
        return pool_tokens(patches.reshape(batch, num_frames, self.grid, self.grid, self.dim))


class VJEPA2Adapter(TeacherAdapter):
    """V-JEPA2 (`VJEPA2Model`, encoder only): tokens of the clip averaged over tubelet time."""

    frame_wise = False

    def __init__(self, model: torch.nn.Module, name: str = "vjepa2"):
        config = model.config
        self.model, self.name = model.eval(), name
        # RoPE positions assume the training crop, so frames are resized to it.
        self.image_size, self.grid = config.crop_size, config.crop_size // config.patch_size
        self.dim = config.hidden_size

    def modules(self) -> list[torch.nn.Module]:
        return [self.model]

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        batch = frames.shape[0]
        x = to_float_images(frames.to(self.device), self.image_size)  # [B, F, 3, S, S]
        hidden = self.model(pixel_values_videos=x, skip_predictor=True).last_hidden_state
        times = hidden.shape[1] // (self.grid * self.grid)
        return pool_tokens(hidden.reshape(batch, times, self.grid, self.grid, self.dim))


def load_dinov2(weights: str | Path | None = None) -> Dinov2Adapter:
    """DINOv2 from a local directory or the Hugging Face cache (see `resolve_weights`)."""
    return Dinov2Adapter(load_pretrained("Dinov2Model", DINOV2, resolve_weights(DINOV2, weights)))


def load_vjepa2(weights: str | Path | None = None) -> VJEPA2Adapter:
    """V-JEPA2 from a local directory or the Hugging Face cache (see `resolve_weights`)."""
    return VJEPA2Adapter(load_pretrained("VJEPA2Model", VJEPA2, resolve_weights(VJEPA2, weights)))
