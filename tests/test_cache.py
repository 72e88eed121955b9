"""The teacher cache: round trip, z-scoring, targets, staleness, resumption, and its readers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from synthetic_episodes import write_dataset

import bench.teachers.cache as cache_module
from bench.core.errors import UserError
from bench.data.episodes import episode_files, episode_key
from bench.data.splits import split_files
from bench.data.windows import WindowDataset
from bench.teachers import TeacherCache, build_cache, cache_dir, train_teacher
from bench.teachers.episodes import read_views
from bench.teachers.fields import episode_field
from bench.teachers.training import with_overrides
from models.teachers.pixels import PixelAdapter

TINY = {"steps": 2, "batch_size": 4, "dim": 32, "depth": 1, "time_limit_s": None}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A dataset with its pixels cache (read-only for the tests that use it)."""
    root = write_dataset(tmp_path_factory.mktemp("cache"), episodes_per_task=3, steps=45)
    build_cache("pixels", root, progress=False)
    return root


@pytest.fixture
def fresh(tmp_path: Path) -> Path:
    """A dataset of its own, for tests that change it."""
    return write_dataset(tmp_path / "data", episodes_per_task=2, steps=36)


def _raw_fields(root: Path) -> dict[str, np.ndarray]:
    return {
        episode_key(p): episode_field(PixelAdapter(), *read_views(p)) for p in episode_files(root)
    }


def test_cache_round_trips_z_scored_with_training_statistics(built: Path) -> None:
    cache = TeacherCache.open(built, "pixels")
    raw = _raw_fields(built)
    assert cache.dim == 48 and sorted(cache.keys) == sorted(raw)
    train = np.concatenate([raw[episode_key(p)] for p in split_files(built, "train")])
    mean = train.reshape(-1, 48).mean(0)
    std = train.reshape(-1, 48).std(0)
    std = np.where(std > 1e-6, std, 1.0)
    for key, field in raw.items():
        got = cache.field(key)
        assert got.dtype == np.float32 and got.shape == (46, 128, 48)
        np.testing.assert_allclose(got, (field - mean) / std, atol=2e-2, rtol=2e-3)
    train_z = np.concatenate([cache.field(episode_key(p)) for p in split_files(built, "train")])
    np.testing.assert_allclose(train_z.reshape(-1, 48).mean(0), 0, atol=1e-2)


def test_targets_are_s0_and_the_horizon_means(built: Path) -> None:
    cache = TeacherCache.open(built, "pixels")
    key = cache.keys[0]
    field = cache.field(key)
    for t in (0, 7, 30, 45):  # the last ones run past the end: indices clamp to frame 45
        idx = np.minimum(t + 4 * np.arange(9), 45)
        expected = np.stack([field[idx[0]], field[idx[1:5]].mean(0), field[idx[5:9]].mean(0)])
        np.testing.assert_allclose(cache.targets(key, t), expected, atol=1e-5)
    assert cache.targets(key, 3).dtype == np.float32
    with pytest.raises(IndexError):
        cache.targets(key, 46)


def test_fresh_cache_is_reused_without_recomputing(built: Path) -> None:
    root = cache_dir(built, "pixels")
    files = sorted((root / "fields").rglob("*.npy")) + [root / "manifest.json"]
    before = [p.stat().st_mtime_ns for p in files]
    assert build_cache("pixels", built, progress=False) == root
    assert [p.stat().st_mtime_ns for p in files] == before


def test_missing_cache_says_which_command_builds_it(fresh: Path) -> None:
    with pytest.raises(UserError, match=r"perturbation-suite cache --teacher pixels --data"):
        TeacherCache.open(fresh, "pixels")
    with pytest.raises(UserError, match="no field to cache"):
        build_cache("none", fresh, progress=False)


def test_changed_dataset_makes_the_cache_stale_and_only_that_episode_is_rebuilt(fresh: Path):
    build_cache("pixels", fresh, progress=False)
    path = episode_files(fresh)[0]
    with h5py.File(path, "a") as f:  # re-record one episode: new pixels
        f["obs/wrist"][...] = 255 - f["obs/wrist"][()]
    with pytest.raises(UserError, match=r"stale \(built for dataset .*rebuild it with"):
        TeacherCache.open(fresh, "pixels")
    build_cache("pixels", fresh, progress=False)
    manifest = json.loads((cache_dir(fresh, "pixels") / "manifest.json").read_text())
    assert manifest["computed"] == 1
    cache = TeacherCache.open(fresh, "pixels")
    raw = episode_field(PixelAdapter(), *read_views(path))
    z = (raw - np.asarray(manifest["mean"], np.float32)) / np.asarray(manifest["std"], np.float32)
    np.testing.assert_allclose(cache.field(episode_key(path)), z, atol=2e-2, rtol=2e-3)


def test_removed_episode_makes_the_cache_stale(fresh: Path) -> None:
    build_cache("pixels", fresh, progress=False)
    gone = episode_files(fresh)[-1]
    gone.unlink()
    with pytest.raises(UserError, match="stale"):
        TeacherCache.open(fresh, "pixels")
    build_cache("pixels", fresh, progress=False)
    assert episode_key(gone) not in TeacherCache.open(fresh, "pixels").keys
    assert not list(
        (cache_dir(fresh, "pixels") / "fields" / gone.parent.name).glob(f"{gone.stem}.*")
    )


def test_retrained_teacher_makes_the_cache_stale(fresh: Path) -> None:
    from safetensors.torch import load_file, save_file

    model = train_teacher("geom-mini", fresh, args=with_overrides("quick", **TINY), progress=False)
    build_cache("geom-mini", fresh, progress=False)
    assert TeacherCache.open(fresh, "geom-mini").dim == 32
    weights = load_file(model / "model.safetensors")  # new weights, as a retraining writes
    weights["norm.weight"] += 0.5
    save_file(weights, model / "model.safetensors")
    with pytest.raises(UserError, match="stale .*geom-mini weights"):
        TeacherCache.open(fresh, "geom-mini")
    build_cache("geom-mini", fresh, progress=False)
    TeacherCache.open(fresh, "geom-mini")


def test_interrupted_build_is_detected_and_resumed(fresh: Path, monkeypatch) -> None:
    real_field, calls = cache_module.episode_field, []

    def dies_on_third(*args, **kwargs):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        return real_field(*args, **kwargs)

    monkeypatch.setattr(cache_module, "episode_field", dies_on_third)
    with pytest.raises(KeyboardInterrupt):
        build_cache("pixels", fresh, progress=False)
    with pytest.raises(UserError, match="incomplete .*resume it with"):
        TeacherCache.open(fresh, "pixels")
    monkeypatch.setattr(cache_module, "episode_field", real_field)
    build_cache("pixels", fresh, progress=False)
    manifest = json.loads((cache_dir(fresh, "pixels") / "manifest.json").read_text())
    assert manifest["complete"] and manifest["computed"] == len(episode_files(fresh)) - 2
    assert not list(cache_dir(fresh, "pixels").rglob("*.tmp-*"))


def test_cache_moves_with_its_dataset(built: Path, tmp_path: Path) -> None:
    """A copy that keeps file times (cp -a, rsync -a) is the same dataset."""
    copy = tmp_path / "copy"
    shutil.copytree(built, copy)
    assert TeacherCache.open(copy, "pixels").dim == 48


def test_window_dataset_reads_targets_from_the_cache(built: Path) -> None:
    ds = WindowDataset(built, split="train", teacher="pixels")
    item = ds[5]
    assert tuple(item["teacher"].shape) == (3, 128, 48)
    key = episode_key(ds.files[item["episode"]])
    expected = TeacherCache.open(built, "pixels").targets(key, item["t"])
    np.testing.assert_allclose(item["teacher"].numpy(), expected)
