"""The teacher-field cache: computed once per (dataset, teacher), read by training and probes.

Layout under ``DIR/teacher_cache/<teacher>/``:

- ``fields/<task>/ep_<seed>.npy``: float16 [T+1, 128, D], the episode's field standardised by the
  episode's own per-channel mean and std (so float16 keeps its precision on every channel);
- ``fields/<task>/ep_<seed>.moments.npz``: those mean/std, the channel sums for the global
  statistics, and what the episode was computed from (source file signature, teacher weights,
  code version). Written after the field, so its presence marks the episode done (resumable);
- ``manifest.json``: dataset hash, teacher id and weights fingerprint, code version, dim, the
  per-channel z-score statistics of the training split (diagonal, not whitening) and
  ``complete``. Every file is written to a temporary name and renamed.

Reads return the z-scored field: (x - mean_train) / std_train, with the per-episode
standardisation folded into one affine map per episode.
"""

from __future__ import annotations

import fcntl
import functools
import json
import sys
import time
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import bench
from bench.core.devices import device_label, resolve_device
from bench.core.errors import UserError
from bench.core.files import atomic_write, atomic_write_json
from bench.core.vocabulary import BROAD_TEACHERS, MINI_TEACHERS
from bench.data.episodes import episode_key
from bench.data.splits import split_files
from bench.data.timeline import HORIZON_SAMPLES, sample_indices
from bench.teachers.episodes import dataset_hash, episode_signature, list_episodes, read_views
from bench.teachers.fields import episode_field
from bench.teachers.registry import (
    broad_weights,
    check_name,
    fingerprint,
    load_teacher,
    mini_dir,
)
from bench.teachers.training import train_teacher

FIELD_FORMAT = 1  # bump when the field construction changes: every cache is then rebuilt
STD_FLOOR = 1e-6  # channels flatter than this are left unscaled (std taken as 1)
_OPEN_EPISODES = 64  # memory maps kept open per cache


def field_format() -> str:
    """Identity of the field construction: caches built by another are rebuilt."""
    return f"arps-bench {bench.__version__} field-format {FIELD_FORMAT}"


def cache_dir(data_dir: str | Path, teacher: str) -> Path:
    return Path(data_dir) / "teacher_cache" / teacher


def cache_command(teacher: str, data_dir: str | Path) -> str:
    return f"perturbation-suite cache --teacher {teacher} --data {data_dir}"


def _check_teacher(teacher: str) -> None:
    if teacher == "none":
        raise UserError(
            "teacher 'none' has no field to cache: it trains without the state loss "
            "(the diagnostics' 'none' row is the parameter-free 'pixels' field)"
        )
    check_name(teacher)


def _write_json(path: Path, obj: dict) -> None:
    atomic_write_json(path, obj, fsync=True, indent=1)


@contextmanager
def _locked(root: Path):
    """One builder at a time per cache (parallel jobs of a grid may ask for the same one)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _paths(root: Path, key: str) -> tuple[Path, Path]:
    base = root / "fields" / key
    return base.with_name(base.name + ".npy"), base.with_name(base.name + ".moments.npz")


def _identity(teacher: str, data_dir: Path, files: list[Path], weights: str | None) -> dict:
    return {
        "teacher": teacher,
        "teacher_fingerprint": fingerprint(teacher, data_dir, weights),
        "weights": str(weights) if weights else None,
        "dataset_hash": dataset_hash(data_dir, files),
        "code_version": field_format(),
    }


def teacher_source(teacher: str, weights: str | Path | None) -> dict | None:
    """What a broad teacher was pretrained on (config.json's `training.corpus`: the corpus's
    content hash, recipe and sizes), recorded in the cache's manifest; None for other teachers."""
    if teacher not in BROAD_TEACHERS or weights is None:
        return None
    config = Path(weights) / "config.json"
    if not config.is_file():
        return None
    return json.loads(config.read_text()).get("training", {}).get("corpus")


def _read_manifest(root: Path) -> dict | None:
    path = root / "manifest.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UserError(f"{path}: not valid JSON ({err}); delete it and rebuild") from err


def _is_fresh(manifest: dict | None, ident: dict) -> bool:
    return bool(manifest and manifest.get("complete")) and all(
        manifest.get(k) == ident[k]
        for k in ("teacher", "teacher_fingerprint", "dataset_hash", "code_version")
    )


def _episode_done(root: Path, key: str, signature: str, ident: dict) -> bool:
    """True when the episode's files exist and were computed from this file and these weights."""
    field_path, moments_path = _paths(root, key)
    if not (field_path.is_file() and moments_path.is_file()):
        return False
    try:
        with np.load(moments_path) as m:
            made_from = (str(m["source"]), str(m["teacher_fingerprint"]), str(m["code_version"]))
    except (OSError, KeyError, ValueError):
        return False
    return made_from == (signature, ident["teacher_fingerprint"], ident["code_version"])


def _write_episode(root: Path, key: str, field: np.ndarray, signature: str, ident: dict) -> None:
    flat = field.reshape(-1, field.shape[-1]).astype(np.float64)
    total, total_sq = flat.sum(0), np.square(flat).sum(0)
    mean = total / len(flat)
    std = np.sqrt(np.maximum(total_sq / len(flat) - mean**2, 0.0))
    std = np.where(std > STD_FLOOR, std, 1.0)
    standardised = ((field - mean) / std).astype(np.float16)
    field_path, moments_path = _paths(root, key)
    atomic_write(field_path, lambda f: np.save(f, standardised), fsync=True)
    arrays = {
        "mean": mean.astype(np.float32),
        "std": std.astype(np.float32),
        "sum": total,
        "sum_sq": total_sq,
        "count": np.int64(len(flat)),
        "source": np.str_(signature),
        "teacher_fingerprint": np.str_(ident["teacher_fingerprint"]),
        "code_version": np.str_(ident["code_version"]),
    }
    atomic_write(moments_path, lambda f: np.savez(f, **arrays), fsync=True)


def _train_statistics(root: Path, keys: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std over every frame and position of the given episodes."""
    total = total_sq = None
    count = 0
    for key in keys:
        with np.load(_paths(root, key)[1]) as m:
            total = m["sum"] if total is None else total + m["sum"]
            total_sq = m["sum_sq"] if total_sq is None else total_sq + m["sum_sq"]
            count += int(m["count"])
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0))
    return mean, np.where(std > STD_FLOOR, std, 1.0)


def _remove_orphans(root: Path, keys: set[str]) -> None:
    """Drops the files of episodes that are no longer in the dataset."""
    for path in (root / "fields").glob("*/*.moments.npz"):
        key = f"{path.parent.name}/{path.name.removesuffix('.moments.npz')}"
        if key not in keys:
            path.unlink()
            _paths(root, key)[0].unlink(missing_ok=True)


def build_cache(
    teacher: str,
    data_dir: str | Path,
    profile: str = "quick",
    *,
    weights: str | Path | None = None,
    device: str | None = None,
    batch_size: int = 32,
    threads: int | None = None,
    progress: bool = True,
    corpus: str | Path | None = None,
) -> Path:
    """Computes the teacher's field for every episode and returns the cache directory.

    Idempotent: returns at once when a fresh cache exists; rebuilds when the dataset, the
    teacher's weights or the code version changed; resumes an interrupted build episode by
    episode. A missing mini teacher is first trained at `profile`. `threads` sets torch's CPU
    threads (one per process is fastest when several jobs share the cores). `device` (cpu by
    default, cuda or auto) runs the teacher, and the training of a missing mini teacher. A broad
    teacher (`jepa-broad`, `dino-broad`) is read from `weights` or CORPUS/teachers/<name>/
    (`corpus`), pretrained on the corpus first when missing there.
    """
    import torch

    if threads:
        torch.set_num_threads(threads)

    _check_teacher(teacher)
    device = resolve_device(device)
    data_dir = Path(data_dir)
    files = list_episodes(data_dir)
    if teacher in MINI_TEACHERS and weights is None:
        if not (mini_dir(data_dir, teacher) / "model.safetensors").is_file():
            train_teacher(
                teacher, data_dir, profile, device=device, threads=threads, progress=progress
            )
    if teacher in BROAD_TEACHERS:
        weights = broad_weights(teacher, weights, corpus)
        if corpus is not None and not (Path(weights) / "model.safetensors").is_file():
            train_teacher(teacher, corpus, profile, out=weights, device=device, threads=threads,
                          progress=progress)  # fmt: skip
    root = cache_dir(data_dir, teacher)
    with _locked(root):
        ident = _identity(teacher, data_dir, files, str(weights) if weights else None)
        if _is_fresh(_read_manifest(root), ident):
            return root
        _write_json(root / "manifest.json", {**ident, "complete": False})
        start = time.perf_counter()
        loader = functools.partial(load_teacher, teacher, data_dir, weights, device)
        lengths, computed = _compute_episodes(root, files, ident, loader, batch_size, progress)
        _remove_orphans(root, set(lengths))
        manifest = _complete_manifest(root, data_dir, ident, lengths)
        manifest["teacher_source"] = teacher_source(teacher, weights)
        manifest.update(seconds=round(time.perf_counter() - start, 2), computed=computed,
                        device=device_label(device))  # fmt: skip
        _write_json(root / "manifest.json", manifest)
    if progress:
        print(
            f"cache {teacher}: {computed} of {len(files)} episodes computed, D = "
            f"{manifest['dim']}, {manifest['seconds']:.1f}s -> {root}",
            file=sys.stderr,
        )
    return root


def _compute_episodes(root, files, ident, loader, batch_size, progress) -> tuple[dict, int]:
    """Computes every episode not already done; returns ({key: T+1}, episodes computed). The
    teacher is only loaded when some episode needs it."""
    from tqdm import tqdm

    adapter, computed, lengths = None, 0, {}
    for path in tqdm(files, desc=f"cache {ident['teacher']}", unit="ep", disable=not progress):
        key, signature = episode_key(path), episode_signature(path)
        if not _episode_done(root, key, signature, ident):
            adapter = adapter or loader()
            field = episode_field(adapter, *read_views(path), batch_size=batch_size)
            _write_episode(root, key, field, signature, ident)
            computed += 1
        lengths[key] = int(np.load(_paths(root, key)[0], mmap_mode="r").shape[0])
    return lengths, computed


def _complete_manifest(root: Path, data_dir: Path, ident: dict, lengths: dict) -> dict:
    """The manifest of a finished build, with the training split's z-score statistics."""
    train_keys = [episode_key(p) for p in split_files(data_dir, "train")] or list(lengths)
    mean, std = _train_statistics(root, train_keys)
    return {
        **ident,
        "complete": True,
        "dim": int(len(mean)),
        "positions": 128,
        "episodes": lengths,
        "stats_split": "train",
        "stats_episodes": len(train_keys),
        "mean": mean.tolist(),
        "std": std.tolist(),
    }


class TeacherCache:
    """Read access to a fresh cache (see the module docstring)."""

    def __init__(self, root: Path, manifest: dict):
        self.root, self.manifest = root, manifest
        self.teacher: str = manifest["teacher"]
        self.dim: int = int(manifest["dim"])
        self.lengths: dict[str, int] = manifest["episodes"]
        self._mean = np.asarray(manifest["mean"], np.float32)
        self._std = np.asarray(manifest["std"], np.float32)
        self._open: OrderedDict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()

    @classmethod
    def open(cls, data_dir: str | Path, teacher: str) -> TeacherCache:
        """The cache of `teacher` for the dataset; a UserError when it is missing, incomplete or
        stale (built from other data, other weights or another code version)."""
        _check_teacher(teacher)
        data_dir = Path(data_dir)
        root = cache_dir(data_dir, teacher)
        build = cache_command(teacher, data_dir)
        manifest = _read_manifest(root)
        if manifest is None:
            raise UserError(f"no {teacher} teacher cache in {root}: build it with `{build}`")
        if not manifest.get("complete"):
            raise UserError(
                f"the {teacher} teacher cache in {root} is incomplete (interrupted "
                f"build): resume it with `{build}`"
            )
        reasons = []
        current = dataset_hash(data_dir)
        if manifest.get("dataset_hash") != current:
            reasons.append(
                f"built for dataset {manifest.get('dataset_hash')}, the data in "
                f"{data_dir} is now {current}"
            )
        if manifest.get("code_version") != field_format():
            reasons.append(f"built by {manifest.get('code_version')}, this is {field_format()}")
        try:
            weights_now = fingerprint(teacher, data_dir, manifest.get("weights"))
        except UserError:
            weights_now = manifest.get(
                "teacher_fingerprint"
            )  # weights not here: nothing to compare
        if weights_now != manifest.get("teacher_fingerprint"):
            reasons.append(
                f"built from {teacher} weights {manifest.get('teacher_fingerprint')}, "
                f"the weights are now {weights_now}"
            )
        if reasons:
            raise UserError(
                f"the {teacher} teacher cache in {root} is stale ({'; '.join(reasons)})"
                f": rebuild it with `{build}`"
            )
        return cls(root, manifest)

    @property
    def keys(self) -> list[str]:
        return list(self.lengths)

    def _episode(self, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(float16 memmap, scale, shift) with z = stored * scale + shift."""
        if key in self._open:
            self._open.move_to_end(key)
            return self._open[key]
        if key not in self.lengths:
            raise KeyError(f"episode {key!r} is not in the {self.teacher} cache at {self.root}")
        field_path, moments_path = _paths(self.root, key)
        with np.load(moments_path) as m:
            scale = m["std"] / self._std
            shift = (m["mean"] - self._mean) / self._std
        entry = (
            np.load(field_path, mmap_mode="r"),
            scale.astype(np.float32),
            shift.astype(np.float32),
        )
        self._open[key] = entry
        if len(self._open) > _OPEN_EPISODES:
            self._open.popitem(last=False)
        return entry

    def field(self, episode_key: str) -> np.ndarray:
        """float32 [T+1, 128, D]: the z-scored field of every endpoint of the episode."""
        stored, scale, shift = self._episode(episode_key)
        return np.asarray(stored, np.float32) * scale + shift

    def targets(self, episode_key: str, t: int) -> np.ndarray:
        """float32 [3, 128, D] = (T_t, T_{t+1}, T_{t+2}): the field at s0 and the means of the
        fields at s1..s4 and s5..s8 (indices past the end clamped to the last frame)."""
        stored, scale, shift = self._episode(episode_key)
        last = len(stored) - 1
        if not 0 <= t <= last:
            raise IndexError(f"t = {t} is outside episode {episode_key} (0..{last})")
        idx, _ = sample_indices(t, last)
        rows = np.asarray(stored[idx], np.float32) * scale + shift  # [9, 128, D]
        near, far = list(HORIZON_SAMPLES[1]), list(HORIZON_SAMPLES[2])
        return np.stack([rows[0], rows[near].mean(0), rows[far].mean(0)])
