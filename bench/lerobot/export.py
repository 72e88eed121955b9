"""`perturbation-suite export --format lerobot DATA OUT`: our demonstrations (docs/data.md) as a
LeRobotDataset in LeRobot 0.4's on-disk format (codebase v3.0), written with pyarrow and pandas
without importing lerobot (its torch pin keeps it out of this environment).

    OUT/
      data/chunk-000/file-000.parquet     frames: both cameras (PNG in the parquet, LeRobot's
                                          `image` dtype), observation.state, action, timestamp,
                                          frame_index, episode_index, index, task_index
      meta/info.json                      features, fps, counts, paths
      meta/stats.json                     per-feature statistics (bench/lerobot/stats.py)
      meta/tasks.parquet                  task (our instruction) -> task_index
      meta/episodes/chunk-000/file-000.parquet   one row per episode: its frames' range, file,
                                          tasks and statistics
      meta/source.json                    ours, not LeRobot's: where each episode came from

A LeRobot frame k pairs observation k with action k, so an episode of T actions (T + 1
recorded observations) gives T frames: the observation after the last action, which no action
follows, is left out. Frame and episode counts therefore match `meta.json`'s `episodes`.

The dataset is written in a hidden directory beside OUT and renamed into place at the end: a
failed or killed export leaves OUT as it was (absent, or the previous export).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from bench.core.errors import ConfigError, UserError, choices_hint
from bench.data.episodes import episode_files, episode_key, load_meta
from bench.data.splits import split_files
from bench.lerobot import features as F
from bench.lerobot.stats import channel_histogram, image_stats, jsonable, vector_stats

CHUNKS_SIZE = 1000  # files per chunk directory (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_FILE_MB = 100  # a data file is closed once this big (DEFAULT_DATA_FILE_SIZE_IN_MB)
VIDEO_FILE_MB = 200  # LeRobot's default, recorded in info.json; no videos are written
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
FORMATS = ("lerobot",)


@dataclass
class SourceEpisode:
    """One of our episodes, checked to be exportable before anything is written."""

    path: Path
    key: str  # <task>/ep_<seed>
    task: str
    instruction: str
    seed: int
    steps: int  # actions; the export's frames
    sizes: dict[str, tuple[int, int]]  # camera -> (H, W)


@dataclass
class ExportReport:
    out: Path
    episodes: int
    frames: int
    tasks: list[str]
    fps: int
    data_files: int
    bytes: int
    seconds: float

    def summary(self) -> str:
        return (
            f"exported {self.episodes} episodes ({self.frames} frames, {len(self.tasks)} "
            f"task{'s' if len(self.tasks) != 1 else ''}) as a LeRobotDataset {F.CODEBASE_VERSION} "
            f"at {self.fps} fps to {self.out} ({self.data_files} data file"
            f"{'s' if self.data_files != 1 else ''}, {self.bytes / 1e6:.1f} MB, "
            f"{self.seconds:.1f} s)\n"
            f"load it with LeRobotDataset('local/{self.out.name}', root='{self.out}'); "
            f"train with lerobot-train --dataset.repo_id=local/{self.out.name} "
            f"--dataset.root={self.out} (docs/policies.md, LeRobot)"
        )


def export_lerobot(
    data_dir: str | Path,
    out: str | Path,
    tasks: list[str] | None = None,
    split: str = "all",
    fps: int = F.DEFAULT_FPS,
    overwrite: bool = False,
) -> ExportReport:
    """Writes the episodes of `data_dir` (those of `tasks` and `split`, in task then seed
    order) as a LeRobotDataset at `out`; refuses an existing `out` unless `overwrite`."""
    start = time.perf_counter()
    data_dir, out = Path(data_dir), Path(out)
    if fps < 1:
        raise UserError(f"--fps must be a positive number of frames per second, got {fps}")
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out} exists: pass --overwrite to replace it, or give another OUT")
    if out.resolve() == data_dir.resolve() or data_dir.resolve() in out.resolve().parents:
        raise UserError(f"{out}: OUT must lie outside the dataset {data_dir}")
    sources = source_episodes(data_dir, tasks, split)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        writer = _DatasetWriter(tmp, fps, sources[0].sizes)
        for episode_index, source in enumerate(sources):
            writer.add(episode_index, source)
        writer.finish(_provenance(data_dir, split, sources))
        _replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return ExportReport(
        out,
        len(sources),
        writer.frames,
        list(writer.tasks),
        fps,
        writer.files,
        size,
        time.perf_counter() - start,
    )


def source_episodes(data_dir: Path, tasks: list[str] | None, split: str) -> list[SourceEpisode]:
    """The episodes to export, each checked (shapes, dtypes, attributes) without reading its
    images; the first bad one is refused naming its file and field."""
    meta = load_meta(data_dir)
    if split not in ("all", "train", "val"):
        raise UserError(f"--split must be all, train or val, got {split!r}")
    files = split_files(data_dir, split)
    present = sorted({p.parent.name for p in episode_files(data_dir)})
    for task in tasks or ():
        if task not in present:
            raise UserError(
                f"task {task!r} has no episodes in {data_dir}{choices_hint(task, present)}"
            )
    files = [p for p in files if tasks is None or p.parent.name in tasks]
    if not files:
        raise UserError(
            f"{data_dir}: no episodes to export (split {split}, tasks {tasks or 'all'})"
        )
    sources = [check_episode(p, meta) for p in files]
    first = sources[0]
    for s in sources[1:]:
        if s.sizes != first.sizes:
            raise ConfigError(
                str(s.path),
                "obs",
                f"expected the cameras {first.sizes} of "
                f"{first.path.name} (a dataset has one resolution), got {s.sizes}",
            )
    return sources


def check_episode(path: Path, meta: dict[str, Any]) -> SourceEpisode:
    """One episode's layout (docs/data.md) checked: T actions of pd_ee_delta_pos, T + 1 proprio
    rows of 18 and T + 1 uint8 frames of each camera, an instruction."""
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ConfigError(
            str(path), "", f"expected an HDF5 episode, could not open it ({err})"
        ) from None
    with f:

        def field(name: str, dtype_kind: str, shape: str) -> h5py.Dataset:
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise ConfigError(str(path), name, f"missing: expected {shape} (docs/data.md)")
            if f[name].dtype.kind != dtype_kind:
                raise ConfigError(str(path), name, f"expected {shape}, got dtype {f[name].dtype}")
            return f[name]

        actions = field("actions", "f", f"float32 [T, {len(F.ACTION_NAMES)}]")
        if actions.ndim != 2 or actions.shape[1] != len(F.ACTION_NAMES) or actions.shape[0] < 1:
            raise ConfigError(
                str(path),
                "actions",
                f"expected [T >= 1, {len(F.ACTION_NAMES)}] "
                f"({F.CONTROL_MODE}: dx, dy, dz, gripper), got {actions.shape}",
            )
        steps = int(actions.shape[0])
        proprio = field("proprio", "f", f"float32 [T + 1, {len(F.STATE_NAMES)}]")
        if proprio.shape != (steps + 1, len(F.STATE_NAMES)):
            raise ConfigError(
                str(path),
                "proprio",
                f"expected [{steps + 1}, {len(F.STATE_NAMES)}] "
                f"(T + 1 rows for T = {steps} actions), got {proprio.shape}",
            )
        sizes = {}
        for camera in F.CAMERAS:
            name = f"obs/{camera}"
            frames = field(name, "u", "uint8 [T + 1, H, W, 3]")
            if (
                frames.dtype != np.uint8
                or frames.ndim != 4
                or frames.shape[0] != steps + 1
                or frames.shape[3] != 3
            ):
                raise ConfigError(
                    str(path),
                    name,
                    f"expected uint8 [{steps + 1}, H, W, 3] "
                    f"(T + 1 frames for T = {steps} actions), got {frames.dtype} "
                    f"{frames.shape}",
                )
            sizes[camera] = (int(frames.shape[1]), int(frames.shape[2]))
        attrs = dict(f.attrs)
    mode = str(attrs.get("control_mode", F.CONTROL_MODE))
    if mode != F.CONTROL_MODE:
        raise ConfigError(str(path), "attrs.control_mode", f"expected {F.CONTROL_MODE}, got {mode}")
    instruction = attrs.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        raise ConfigError(str(path), "attrs.instruction", "expected the task's instruction (text)")
    expected = meta.get("resolution")
    if expected and any(list(sizes[c]) != list(expected.get(c, sizes[c])) for c in sizes):
        raise ConfigError(
            str(path), "obs", f"expected the resolution of meta.json {expected}, got {sizes}"
        )
    seed = int(attrs.get("seed", path.stem.split("_")[-1]))
    task = str(attrs.get("task", path.parent.name))
    return SourceEpisode(path, episode_key(path), task, instruction, seed, steps, sizes)


def _read(source: SourceEpisode) -> dict[str, np.ndarray]:
    """The frames of one episode: every array cut to its T frames, values checked."""
    with h5py.File(source.path, "r") as f:
        actions = f["actions"][()].astype(np.float32)
        ep = {F.ACTION: actions, F.STATE: f["proprio"][: source.steps].astype(np.float32)}
        for camera in F.CAMERAS:
            ep[camera] = f[f"obs/{camera}"][: source.steps]
    for name, values in ((F.ACTION, actions), ("proprio", ep[F.STATE])):
        if not np.all(np.isfinite(values)):
            raise ConfigError(
                str(source.path),
                name if name == "proprio" else "actions",
                "expected finite values, found NaN or inf",
            )
    if np.abs(actions).max() > 1.0 + 1e-6:
        raise ConfigError(
            str(source.path),
            "actions",
            f"expected normalised {F.CONTROL_MODE} "
            f"actions in [-1, 1], found {np.abs(actions).max():.3g}",
        )
    return ep


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)  # as LeRobot writes them
    return buffer.getvalue()


class _DatasetWriter:
    """Writes frames episode by episode into data files of <= DATA_FILE_MB, keeping the
    statistics and the episode rows for `meta/` at the end."""

    def __init__(self, root: Path, fps: int, sizes: dict[str, tuple[int, int]]) -> None:
        import pyarrow as pa

        self.root, self.fps, self.sizes = root, fps, sizes
        self.features = lerobot_features(sizes)
        image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        fields = [(F.image_key(c), image) for c in F.CAMERAS]
        fields += [
            (F.STATE, pa.list_(pa.float32(), len(F.STATE_NAMES))),
            (F.ACTION, pa.list_(pa.float32(), len(F.ACTION_NAMES))),
            ("timestamp", pa.float32()),
        ]
        fields += [(name, pa.int64()) for name in INDEX_FEATURES[1:]]
        hf = {"info": {"features": huggingface_features(self.features)}}
        self.schema = pa.schema(fields, metadata={"huggingface": json.dumps(hf)})
        self.tasks: dict[str, int] = {}  # instruction -> task_index
        self.frames = self.files = 0
        self.episodes: list[dict[str, Any]] = []
        self.vectors: dict[str, list[np.ndarray]] = {
            k: [] for k in (F.STATE, F.ACTION, *INDEX_FEATURES)
        }
        self.histograms = {c: np.zeros((3, 256), np.int64) for c in F.CAMERAS}
        self._writer: Any = None
        self._file = (0, -1)  # chunk, file index of the open data file
        self._file_bytes = 0

    def add(self, episode_index: int, source: SourceEpisode) -> None:
        import pyarrow as pa

        ep = _read(source)
        n = source.steps
        task_index = self.tasks.setdefault(source.instruction, len(self.tasks))
        columns: dict[str, Any] = {}
        for camera in F.CAMERAS:
            columns[F.image_key(camera)] = [{"bytes": _png(im), "path": None} for im in ep[camera]]
        index = {
            "timestamp": (np.arange(n) / self.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, episode_index, np.int64),
            "index": np.arange(self.frames, self.frames + n, dtype=np.int64),
            "task_index": np.full(n, task_index, np.int64),
        }
        columns[F.STATE], columns[F.ACTION] = list(ep[F.STATE]), list(ep[F.ACTION])
        columns.update(index)
        png_bytes = sum(len(v["bytes"]) for c in F.CAMERAS for v in columns[F.image_key(c)])
        self._open_for(png_bytes + n * 4 * (len(F.STATE_NAMES) + len(F.ACTION_NAMES) + 10))
        self._writer.write_table(pa.Table.from_pydict(columns, schema=self.schema))

        episode_stats = {F.STATE: vector_stats(ep[F.STATE]), F.ACTION: vector_stats(ep[F.ACTION])}
        for camera in F.CAMERAS:
            hist = channel_histogram(ep[camera])
            self.histograms[camera] += hist
            episode_stats[F.image_key(camera)] = image_stats(hist, n)
        for name, values in index.items():
            episode_stats[name] = vector_stats(values)
        for name in self.vectors:
            self.vectors[name].append(ep[name] if name in ep else index[name])
        chunk, file = self._file
        row: dict[str, Any] = {
            "episode_index": episode_index,
            "tasks": [source.instruction],
            "length": n,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + n,
        }
        for feature, stats in jsonable(episode_stats).items():
            row.update({f"stats/{feature}/{k}": v for k, v in stats.items()})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episodes.append(row)
        self.frames += n

    def _open_for(self, episode_bytes: int) -> None:
        """Opens the next data file where none is open or this episode would overflow it."""
        import pyarrow.parquet as pq

        full = self._file_bytes + episode_bytes >= DATA_FILE_MB * 2**20
        if self._writer is not None and not full:
            self._file_bytes += episode_bytes
            return
        if self._writer is not None:
            self._writer.close()
        chunk, file = self._file
        chunk, file = (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)
        self._file, self._file_bytes, self.files = (chunk, file), episode_bytes, self.files + 1
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = pq.ParquetWriter(
            path, self.schema, compression="snappy", use_dictionary=True
        )

    def finish(self, provenance: dict[str, Any]) -> None:
        """Closes the data file and writes `meta/`."""
        import pandas as pd
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._writer is not None:
            self._writer.close()
        meta = self.root / "meta"
        stats = {name: vector_stats(np.concatenate(v)) for name, v in self.vectors.items()}
        for camera in F.CAMERAS:
            stats[F.image_key(camera)] = image_stats(self.histograms[camera], self.frames)
        _write_json(meta / "stats.json", jsonable(stats))
        tasks = pd.DataFrame({"task_index": list(self.tasks.values())}, index=list(self.tasks))
        tasks.to_parquet(meta / "tasks.parquet")
        episodes_path = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist(self.episodes)
        pq.write_table(table, episodes_path, compression="snappy", use_dictionary=True)
        info = {
            "codebase_version": F.CODEBASE_VERSION,
            "robot_type": F.ROBOT_TYPE,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": VIDEO_FILE_MB,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": self.features,
        }
        _write_json(meta / "info.json", info)
        _write_json(meta / "source.json", provenance)


def lerobot_features(sizes: dict[str, tuple[int, int]]) -> dict[str, dict[str, Any]]:
    """info.json's `features`: both cameras as `image`, the state, the action, then LeRobot's
    own index features, in the order LeRobot lists them."""
    out: dict[str, dict[str, Any]] = {
        F.image_key(c): {
            "dtype": "image",
            "shape": [*sizes[c], 3],
            "names": ["height", "width", "channels"],
        }
        for c in F.CAMERAS
    }
    out[F.STATE] = {"dtype": "float32", "shape": [len(F.STATE_NAMES)], "names": list(F.STATE_NAMES)}
    out[F.ACTION] = {
        "dtype": "float32",
        "shape": [len(F.ACTION_NAMES)],
        "names": list(F.ACTION_NAMES),
    }
    out["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    out.update({k: {"dtype": "int64", "shape": [1], "names": None} for k in INDEX_FEATURES[1:]})
    return out


def huggingface_features(features: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The `datasets.Features` of the frames, as the parquet schema's `huggingface` metadata
    records them (so `datasets` and LeRobot decode the images without being told)."""
    out: dict[str, Any] = {}
    for key, ft in features.items():
        if ft["dtype"] == "image":
            out[key] = {"_type": "Image"}
        elif ft["shape"] == [1]:
            out[key] = {"dtype": ft["dtype"], "_type": "Value"}
        else:
            out[key] = {
                "feature": {"dtype": ft["dtype"], "_type": "Value"},
                "length": ft["shape"][0],
                "_type": "List",
            }
    return out


def _provenance(data_dir: Path, split: str, sources: list[SourceEpisode]) -> dict[str, Any]:
    from bench.core.versions import package_versions

    meta = load_meta(data_dir)
    return {
        "exported_by": "perturbation-suite export --format lerobot",
        "source": str(data_dir),
        "source_dataset_hash": meta.get("dataset_hash"),
        "suite": meta.get("suite"),
        "suite_hash": meta.get("suite_hash"),
        "split": split,
        "hold_steps": meta.get("hold_steps"),
        "control_mode": F.CONTROL_MODE,
        "action_space": F.ACTION_SPACE,
        "state_space": F.STATE_SPACE,
        "frames": "frame k = observation k and action k; the observation after an episode's "
        "last action is left out",
        "episodes": [
            {"episode_index": i, "key": s.key, "task": s.task, "seed": s.seed, "length": s.steps}
            for i, s in enumerate(sources)
        ],
        "versions": dict(package_versions(("arps-bench", "pyarrow", "pandas", "h5py"))),
    }


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False) + "\n")


def _replace(tmp: Path, out: Path) -> None:
    """Moves the finished export into place, replacing an earlier one only at the end."""
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        out.rename(old)
    tmp.rename(out)
    shutil.rmtree(old, ignore_errors=True)
