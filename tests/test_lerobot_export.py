"""`export --format lerobot`: our demonstrations as a LeRobotDataset (codebase v3.0), read back
with pyarrow and compared with the HDF5 episodes frame by frame. LeRobot's own reader is
checked in tests/test_lerobot_env.py, in LeRobot's environment."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from PIL import Image
from synthetic_episodes import TASKS, write_dataset

from bench.cli import main
from bench.core.errors import UserError
from bench.data.episodes import episode_files, read_episode
from bench.data.splits import split_files
from bench.lerobot import features as F
from bench.lerobot.export import export_lerobot
from bench.lerobot.stats import channel_histogram, image_stats

STEPS, SIZE, PER_TASK = 12, 16, 3


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("demos"), PER_TASK, STEPS, SIZE, seed=3)


@pytest.fixture(scope="module")
def exported(demos: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "push"
    report = export_lerobot(demos, out)
    assert (report.episodes, report.frames) == (2 * PER_TASK, 2 * PER_TASK * STEPS)
    return out


def _frames(root: Path) -> pd.DataFrame:
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    return pq.ParquetDataset(files).read().to_pandas()


def _decode(cell: dict) -> np.ndarray:
    assert cell["path"] is None  # the PNG is embedded, as LeRobot's writer embeds it
    return np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"))


def test_export_round_trips_every_frame_action_and_count(demos: Path, exported: Path) -> None:
    frames, info = _frames(exported), json.loads((exported / "meta/info.json").read_text())
    episodes = pd.read_parquet(exported / "meta/episodes/chunk-000/file-000.parquet")
    tasks = pd.read_parquet(exported / "meta/tasks.parquet")
    ours = json.loads((demos / "meta.json").read_text())["episodes"]
    assert info["codebase_version"] == "v3.0" and info["fps"] == F.DEFAULT_FPS
    assert info["total_episodes"] == len(ours) == len(episodes)
    assert info["total_frames"] == sum(ours.values()) == len(frames)
    assert info["video_path"] is None and info["splits"] == {"train": f"0:{len(ours)}"}
    assert list(info["features"]) == [
        *(F.image_key(c) for c in F.CAMERAS),
        F.STATE,
        F.ACTION,
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ]
    assert info["features"][F.ACTION]["names"] == ["dx", "dy", "dz", "gripper"]
    assert info["features"][F.image_key("wrist")]["shape"] == [SIZE, SIZE, 3]
    assert frames["index"].tolist() == list(range(len(frames)))
    task_of = {int(i): t for t, i in zip(tasks.index, tasks["task_index"], strict=True)}
    for episode_index, path in enumerate(episode_files(demos)):  # task, then seed order
        ep = read_episode(path)
        row = episodes.iloc[episode_index]
        mine = frames[frames["episode_index"] == episode_index]
        steps = len(ep["actions"])
        assert row["length"] == len(mine) == steps == ours[f"{path.parent.name}/{path.stem}"]
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (
            mine["index"].iloc[0],
            mine["index"].iloc[-1] + 1,
        )
        assert mine["frame_index"].tolist() == list(range(steps))
        np.testing.assert_allclose(mine["timestamp"], np.arange(steps) / F.DEFAULT_FPS, atol=1e-6)
        np.testing.assert_array_equal(np.stack(mine[F.ACTION]), ep["actions"])
        np.testing.assert_array_equal(np.stack(mine[F.STATE]), ep["proprio"][:steps])
        for camera in F.CAMERAS:  # lossless: every pixel of frame k is observation k's
            decoded = np.stack([_decode(c) for c in mine[F.image_key(camera)]])
            np.testing.assert_array_equal(decoded, ep[camera][:steps])
        instruction = ep["attrs"]["instruction"]
        assert {task_of[i] for i in mine["task_index"]} == {instruction}
        assert list(row["tasks"]) == [instruction]
    assert sorted(tasks.index) == sorted(f"do {t}" for t in TASKS)


def test_statistics_are_those_of_the_frames(demos: Path, exported: Path) -> None:
    stats = json.loads((exported / "meta/stats.json").read_text())
    eps = [read_episode(p) for p in episode_files(demos)]
    actions = np.concatenate([e["actions"] for e in eps])
    np.testing.assert_allclose(stats[F.ACTION]["mean"], actions.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats[F.ACTION]["std"], actions.std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats[F.ACTION]["q50"], np.median(actions, 0), rtol=1e-5)
    assert stats[F.ACTION]["count"] == [len(actions)]
    wrist = np.concatenate([e["wrist"][: len(e["actions"])] for e in eps]) / 255.0
    got = np.array(stats[F.image_key("wrist")]["mean"])
    assert got.shape == (3, 1, 1)  # per channel, as LeRobot normalises images
    np.testing.assert_allclose(got.ravel(), wrist.reshape(-1, 3).mean(0), rtol=1e-6)
    np.testing.assert_allclose(
        np.ravel(stats[F.image_key("wrist")]["std"]), wrist.reshape(-1, 3).std(0), rtol=1e-6
    )
    episodes = pd.read_parquet(exported / "meta/episodes/chunk-000/file-000.parquet")
    first = eps[0]["actions"]
    np.testing.assert_allclose(
        np.array(episodes.iloc[0][f"stats/{F.ACTION}/max"], float), first.max(0), rtol=1e-6
    )


def test_image_statistics_from_the_histogram_match_numpy() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (5, 7, 9, 3), dtype=np.uint8)
    stats, values = image_stats(channel_histogram(frames), 5), frames.reshape(-1, 3) / 255.0
    for key, expected in (
        ("min", values.min(0)),
        ("max", values.max(0)),
        ("mean", values.mean(0)),
        ("std", values.std(0)),
    ):
        np.testing.assert_allclose(stats[key].ravel(), expected, rtol=1e-9, err_msg=key)
    lower = np.quantile(values, 0.9, axis=0, method="inverted_cdf")
    np.testing.assert_allclose(stats["q90"].ravel(), lower, rtol=1e-9)
    assert stats["count"].tolist() == [5]


def test_split_and_task_select_episodes(demos: Path, tmp_path: Path) -> None:
    train = export_lerobot(demos, tmp_path / "train", split="train", tasks=[TASKS[0]])
    expected = [p for p in split_files(demos, "train") if p.parent.name == TASKS[0]]
    assert train.episodes == len(expected) == PER_TASK - 1  # a 3-episode task gives its last to val
    source = json.loads((tmp_path / "train/meta/source.json").read_text())
    assert [e["key"] for e in source["episodes"]] == [f"{p.parent.name}/{p.stem}" for p in expected]
    assert source["split"] == "train" and source["control_mode"] == "pd_ee_delta_pos"
    with pytest.raises(UserError, match="'SynthPsh-v1' has no episodes.*did you mean"):
        export_lerobot(demos, tmp_path / "x", tasks=["SynthPsh-v1"])


def _copy(demos: Path, tmp_path: Path) -> Path:
    bad = tmp_path / "bad"
    shutil.copytree(demos, bad)
    return bad


def _edit(path: Path, name: str, value: np.ndarray | None) -> None:
    with h5py.File(path, "a") as f:
        if name in f:
            del f[name]
        if value is not None:
            f.create_dataset(name, data=value)


def test_bad_episodes_are_refused_naming_file_and_field(demos: Path, tmp_path: Path) -> None:
    bad = _copy(demos, tmp_path)
    victim = episode_files(bad)[1]
    _edit(victim, "obs/wrist", None)
    with pytest.raises(UserError, match=rf"{victim}: obs/wrist: missing"):
        export_lerobot(bad, tmp_path / "out")
    _edit(victim, "obs/wrist", np.zeros((STEPS, SIZE, SIZE, 3), np.uint8))  # one frame short
    with pytest.raises(UserError, match=rf"{victim}: obs/wrist: expected uint8 \[{STEPS + 1}, H"):
        export_lerobot(bad, tmp_path / "out")
    _edit(victim, "obs/wrist", np.zeros((STEPS + 1, SIZE, SIZE, 3), np.uint8))
    _edit(victim, "actions", np.full((STEPS, 4), 3.0, np.float32))
    with pytest.raises(UserError, match=rf"{victim}: actions: expected normalised .* in \[-1, 1\]"):
        export_lerobot(bad, tmp_path / "out")
    _edit(victim, "actions", np.zeros((STEPS, 7), np.float32))
    with pytest.raises(UserError, match=rf"{victim}: actions: expected \[T >= 1, 4\]"):
        export_lerobot(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing half-written is left
    assert not list(tmp_path.glob(".out.tmp-*"))
    with pytest.raises(UserError, match="meta.json is missing"):
        export_lerobot(tmp_path / "nowhere", tmp_path / "out")


def test_out_is_replaced_only_whole(demos: Path, exported: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(exported, out)
    before = sorted((p.relative_to(out), p.read_bytes()) for p in out.rglob("*") if p.is_file())
    with pytest.raises(UserError, match="exists: pass --overwrite"):
        export_lerobot(demos, out)
    bad = _copy(demos, tmp_path)
    _edit(episode_files(bad)[-1], "proprio", np.zeros((STEPS + 1, 15), np.float32))
    with pytest.raises(UserError, match="proprio: expected"):
        export_lerobot(bad, out, overwrite=True)
    after = sorted((p.relative_to(out), p.read_bytes()) for p in out.rglob("*") if p.is_file())
    assert after == before  # the failed overwrite left the earlier export as it was
    export_lerobot(demos, out, tasks=[TASKS[1]], overwrite=True)
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == PER_TASK


def test_cli_exports_and_refuses_with_status_2(demos: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    assert main(["export", "--format", "lerobot", str(demos), str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"exported {2 * PER_TASK} episodes ({2 * PER_TASK * STEPS} frames, 2 tasks)" in printed
    assert main(["export", "--format", "lerobot", str(demos), str(out)]) == 2
    assert "exists: pass --overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["export", "--format", "zarr", str(demos), str(out)])
