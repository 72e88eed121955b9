"""Teacher names -> adapters, and where each teacher's weights live.

- published: ``vjepa2``, ``dinov2`` (transformers), ``vggt`` (the official package); weights
  from ``--weights DIR``, ``ARPS_<NAME>_WEIGHTS`` or the Hugging Face cache, never downloaded.
- offline: ``jepa-mini``, ``dino-mini``, ``geom-mini``, trained here by ``teacher-train`` and
  saved to ``DIR/teachers/<name>/``; ``jepa-broad``, ``dino-broad``, trained the same way on a
  pretraining corpus and saved to ``CORPUS/teachers/<name>/`` (`--corpus CORPUS` or
  `--weights DIR` names them where they serve another dataset).
- baseline: ``pixels`` (parameter-free pooled pixels; the diagnostics' ``none``).
"""

from __future__ import annotations

from pathlib import Path

from bench.core.errors import UserError
from bench.core.vocabulary import (
    BROAD_TEACHERS,
    OFFLINE_TEACHERS,
    PRETRAINED_TEACHERS,
    TEACHERS,
)
from models.teachers import MissingWeightsError, TeacherAdapter, weights_fingerprint


def check_name(name: str) -> str:
    """The name itself, or a UserError listing the known teachers."""
    if name not in TEACHERS:
        raise UserError(f"unknown teacher {name!r}: expected one of {', '.join(TEACHERS)}")
    return name


def mini_dir(data_dir: str | Path, name: str) -> Path:
    """Default home of a mini teacher trained on a dataset."""
    return Path(data_dir) / "teachers" / name


def train_command(name: str, data_dir: str | Path) -> str:
    return f"perturbation-suite teacher-train {name} --data {data_dir}"


def broad_weights(
    name: str, weights: str | Path | None = None, corpus: str | Path | None = None
) -> Path:
    """Where a broad teacher's weights are: `weights`, else CORPUS/teachers/<name>/; a UserError
    when neither is given (its weights belong to a corpus, not to the dataset it serves)."""
    if weights is not None:
        return Path(weights).resolve()
    if corpus is None:
        raise UserError(
            f"{name} is pretrained on a corpus: give the corpus (--corpus CORPUS: its weights "
            f"are CORPUS/teachers/{name}/, trained there first when missing) or --weights DIR"
        )
    return mini_dir(corpus, name).resolve()


def weights_dir(name: str, data_dir: str | Path, weights: str | Path | None = None) -> Path | None:
    """Directory of the teacher's weights (None for `pixels`); MissingWeightsError when a
    published teacher's files are not on this machine."""
    check_name(name)
    if name in BROAD_TEACHERS:
        return broad_weights(name, weights)
    if name in OFFLINE_TEACHERS:
        return Path(weights) if weights else mini_dir(data_dir, name)
    if name == "vggt":
        from models.teachers.vggt import resolve_weights

        return Path(resolve_weights(weights))
    if name in PRETRAINED_TEACHERS:
        from models.teachers import hf

        return hf.resolve_weights(hf.DINOV2 if name == "dinov2" else hf.VJEPA2, weights)
    return None


def fingerprint(name: str, data_dir: str | Path, weights: str | Path | None = None) -> str:
    """Short hash of the teacher's weights ("none" for parameter-free teachers)."""
    try:
        directory = weights_dir(name, data_dir, weights)
    except MissingWeightsError as err:
        raise UserError(str(err)) from err
    if directory is None:
        return "none"
    if name in OFFLINE_TEACHERS and not (directory / "model.safetensors").is_file():
        source = directory.parent.parent if name in BROAD_TEACHERS else data_dir
        raise UserError(
            f"{name} weights not found at {directory}/model.safetensors: train them with "
            f"`{train_command(name, source)}`"
        )
    return weights_fingerprint(directory)


def load_teacher(
    name: str,
    data_dir: str | Path,
    weights: str | Path | None = None,
    device: str | None = None,
) -> TeacherAdapter:
    """The adapter for `name`, on `device` (default: CUDA when available for published
    teachers, else CPU); a UserError saying what to place where when weights are absent."""
    import torch

    check_name(name)
    try:
        if name in OFFLINE_TEACHERS:
            from models.teachers.mini import load_mini

            directory = weights_dir(name, data_dir, weights)
            assert directory is not None
            source = directory.parent.parent if name in BROAD_TEACHERS else data_dir
            adapter = load_mini(directory, name, train_command(name, source))
        elif name == "pixels":
            from models.teachers.pixels import PixelAdapter

            adapter = PixelAdapter()
        elif name == "vggt":
            from models.teachers.vggt import load_vggt

            adapter = load_vggt(weights)
        else:
            from models.teachers import hf

            adapter = hf.load_dinov2(weights) if name == "dinov2" else hf.load_vjepa2(weights)
    except MissingWeightsError as err:
        raise UserError(str(err)) from err
    if device is None:
        device = "cuda" if name in PRETRAINED_TEACHERS and torch.cuda.is_available() else "cpu"
    return adapter.to(device)
