"""Content hashes of a grid job's artefacts that name no path, no time and no machine.

Two reproductions of a grid can be compared stage by stage only if each artefact has a hash of
what it holds, not of where it lies or when it was written: the demonstrations per episode (the
arrays and attributes of each HDF5 file, not its bytes, which hold HDF5's own bookkeeping), a
teacher's weights and a checkpoint's weights (`bench.core.digests.safetensors_digest`), and the
teacher cache (each episode's standardised field and moments, in key order; not the
modification times the cache keeps to know when to rebuild). The orchestrator records them in
each job's ledger record; `bench.repro.compare` sets two grids' side by side.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from bench.core.digests import DIGEST_CHARS, combined, safetensors_digest


def _short(digest: Any) -> str:
    return digest.hexdigest()[:DIGEST_CHARS]


def episode_digest(path: str | Path) -> str:
    """The hash of one demonstration: every dataset (name, dtype, shape, bytes) and attribute of
    the HDF5 file, in name order."""
    import h5py
    import numpy as np

    digest = hashlib.sha256()
    with h5py.File(path, "r") as f:
        names: list[str] = []

        def keep(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                names.append(name)

        f.visititems(keep)
        for name in sorted(names):
            array = np.ascontiguousarray(f[name][()])
            digest.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
            digest.update(array.tobytes())
        attrs = {k: _plain(v) for k, v in f.attrs.items()}
    digest.update(json.dumps(attrs, sort_keys=True, default=str).encode())
    return _short(digest)


def _plain(value: Any) -> Any:
    """An HDF5 attribute as JSON data (numpy scalars and arrays, bytes)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if hasattr(value, "tolist"):
        return value.tolist()
    return value


def dataset_digests(data_dir: str | Path) -> dict[str, Any]:
    """`{"digest": ..., "episodes": {"<task>/ep_<seed>": digest, ...}}` of a demonstration
    folder (the episodes the training reads; meta.json is derived from them)."""
    from bench.data.episodes import episode_files, episode_key

    episodes = {episode_key(p): episode_digest(p) for p in episode_files(data_dir)}
    return {"digest": combined(episodes), "episodes": episodes}


def teacher_digest(data_dir: str | Path, teacher: str) -> str | None:
    """The hash of a mini teacher's weights trained on a dataset (None where there are none)."""
    from bench.teachers.registry import mini_dir

    weights = mini_dir(data_dir, teacher) / "model.safetensors"
    return safetensors_digest(weights) if weights.is_file() else None


def cache_digests(data_dir: str | Path, teacher: str) -> dict[str, Any] | None:
    """`{"digest": ..., "episodes": {key: digest}}` of a teacher cache: each episode's stored
    field (the .npy file: its header and float16 values) with its mean and std; None where the
    cache has no manifest."""
    import numpy as np

    from bench.teachers.cache import cache_dir

    root = cache_dir(data_dir, teacher)
    if not (root / "manifest.json").is_file():
        return None
    episodes = {}
    for field in sorted((root / "fields").glob("*/*.npy")):
        key = f"{field.parent.name}/{field.name.removesuffix('.npy')}"
        digest = hashlib.sha256(field.read_bytes())
        moments = field.with_name(field.name.removesuffix(".npy") + ".moments.npz")
        if moments.is_file():
            with np.load(moments) as m:
                for name in ("mean", "std"):
                    digest.update(np.ascontiguousarray(m[name]).tobytes())
        episodes[key] = _short(digest)
    return {"digest": combined(episodes), "episodes": episodes}


def cache_manifest_digest(data_dir: str | Path, teacher: str) -> str | None:
    """A cheap hash of a finished cache: its manifest's teacher fingerprint, dataset hash and
    z-score statistics (what changes when the cache is rebuilt from other weights); None where
    there is no manifest."""
    from bench.teachers.cache import cache_dir

    path = cache_dir(data_dir, teacher) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    kept = {k: manifest.get(k) for k in ("teacher_fingerprint", "dataset_hash", "mean", "std")}
    return _short(hashlib.sha256(json.dumps(kept, sort_keys=True).encode()))


def stamp(kind: str, params: dict[str, Any]) -> str | None:
    """What a teacher or cache job's output holds now, cheaply (`teacher`: its weights' hash;
    `cache`: `cache_manifest_digest`): the orchestrator's probe compares it with the one the job
    recorded, since a job of another host class may have replaced the output in place."""
    if kind == "teacher":
        return teacher_digest(params["data_dir"], params["teacher"])
    if kind == "cache":
        return cache_manifest_digest(params["data_dir"], params["teacher"])
    raise ValueError(f"no stamp for a {kind} job")
