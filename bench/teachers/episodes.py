"""What the teachers read from a dataset: checked camera frames, depth, and the dataset's identity.

Episode listing, keys and the train/val split come from `bench.data`; this module adds the
shape checks (a bad file is named with its field and what was expected) and the fingerprints
the cache uses to notice that the data changed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np

from bench.core.errors import UserError
from bench.core.vocabulary import VIEWS
from bench.data.episodes import episode_files, episode_key, load_meta


def list_episodes(data_dir: str | Path) -> list[Path]:
    """Every episode file of the dataset, sorted; a UserError when there are none."""
    root = Path(data_dir)
    if not root.is_dir():
        raise UserError(f"{root}: no such dataset directory")
    files = episode_files(root)
    if not files:
        raise UserError(f"{root}: no episodes (expected files <task>/ep_<seed>.h5)")
    return files


def _dataset(f: h5py.File, path: Path, name: str, dtype: type, ndim: int) -> h5py.Dataset:
    if name not in f:
        raise UserError(f"{path}: field {name} is missing (see docs/interfaces.md)")
    ds = f[name]
    if ds.dtype != dtype or ds.ndim != ndim:
        raise UserError(
            f"{path}: field {name}: expected {np.dtype(dtype).name} with {ndim} dimensions, "
            f"found {ds.dtype} {ds.shape}"
        )
    return ds


def read_views(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(third_person, wrist) uint8 [T+1, H, W, 3] of one episode, checked."""
    with h5py.File(path, "r") as f:
        views = [_dataset(f, path, f"obs/{v}", np.uint8, 4)[()] for v in VIEWS]
    for name, arr in zip(("obs/third_person", "obs/wrist"), views, strict=True):
        if arr.shape[-1] != 3 or len(arr) != len(views[0]) or len(arr) == 0:
            raise UserError(
                f"{path}: field {name}: expected uint8 [T+1, H, W, 3] with the same T+1 for "
                f"both cameras, found {arr.shape} (third_person {views[0].shape})"
            )
    return views[0], views[1]


def read_depth(path: Path) -> np.ndarray:
    """uint16 [T+1, H, W] third-person depth in millimetres (0 = no reading)."""
    with h5py.File(path, "r") as f:
        return _dataset(f, path, "obs/third_person_depth", np.uint16, 3)[()]


def read_actions(path: Path) -> np.ndarray:
    """float32 [T, A] actions."""
    with h5py.File(path, "r") as f:
        return _dataset(f, path, "actions", np.float32, 2)[()]


def episode_signature(path: Path) -> str:
    """Size and modification time: changes whenever the file is rewritten."""
    stat = path.stat()
    return f"{stat.st_size}:{stat.st_mtime_ns}"


def dataset_hash(data_dir: str | Path, files: list[Path] | None = None) -> str:
    """Identity of the dataset: meta.json's dataset_hash (when present) and every episode file's
    key and signature, so an added, removed or re-recorded episode changes it."""
    root = Path(data_dir)
    files = list_episodes(root) if files is None else files
    digest = hashlib.sha256()
    if (root / "meta.json").is_file():
        digest.update(str(load_meta(root).get("dataset_hash", "")).encode())
    rows = [(episode_key(p), episode_signature(p)) for p in files]
    digest.update(json.dumps(rows).encode())
    return digest.hexdigest()[:16]
