"""Demonstrations: collection by the scripted experts, the on-disk format, and training windows.

On disk (see docs/data.md): one HDF5 file per episode at `DIR/<task>/ep_<seed>.h5`, written to a
temporary name and renamed, so a killed collection never leaves a half-written episode; seeds on
which the expert failed are marked `DIR/<task>/failed_<seed>` and skipped on rerun. `DIR/meta.json`
describes the dataset (suite hash, resolution, statistics, library versions, dataset hash).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from bench.core.errors import UserError
from bench.data.timeline import sample_indices
from bench.policies.protocol import PROPRIO_DIM, Observation
from bench.suite import IN_DOMAIN, Suite, Variant, load_suite
from bench.tasks import make_expert

CHUNK = 32
VAL_EVERY = 10  # every 10th episode of a task (in seed order) is in the validation split
VIEWS = ("third_person", "wrist")
FORMAT_VERSION = 2  # 2: proprio carries the observed goal position (18 channels, was 15)


# ---------------------------------------------------------------------------------------------
# Collection


@dataclass
class CollectReport:
    """What a collection did, per task."""

    out_dir: Path
    kept: dict[str, int] = field(default_factory=dict)
    failed: dict[str, int] = field(default_factory=dict)
    new: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def summary(self) -> str:
        parts = [
            f"{t}: {self.kept[t]} demos ({self.new.get(t, 0)} new, "
            f"{self.failed.get(t, 0)} expert failures)"
            for t in self.kept
        ]
        return "; ".join(parts) + f" in {self.seconds:.1f}s"


class _Recorder:
    """Observer that keeps every frame, proprio and action of an episode."""

    every_frame = True

    def __init__(self) -> None:
        self.frames: dict[str, list[np.ndarray]] = {
            "third_person": [],
            "wrist": [],
            "third_person_depth": [],
        }
        self.proprio: list[np.ndarray] = []
        self.ee_pos: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def _keep(self, obs: Observation) -> None:
        for key in self.frames:
            self.frames[key].append(obs.images[key])
        self.proprio.append(obs.proprio)
        self.ee_pos.append(obs.privileged["tcp_pos"].astype(np.float32))

    def on_query(self, step: int, obs: Observation, chunk: np.ndarray, policy: Any) -> None:
        if step == 0:
            self._keep(obs)

    def on_step(
        self, step: int, obs: Observation | None, action: np.ndarray, success: bool
    ) -> None:
        self.actions.append(np.asarray(action, np.float32))
        assert obs is not None
        self._keep(obs)


_WORKER: dict[str, Any] = {}


def _init_worker(suite_path: str, render_threads: int | None = None) -> None:
    if render_threads is not None:  # before the first scene creates the renderer
        os.environ.setdefault("LP_NUM_THREADS", str(render_threads))
    import torch

    from bench.sim.env import EnvPool

    torch.set_num_threads(1)
    suite = load_suite(suite_path)
    _WORKER.update(suite=suite, pool=EnvPool(suite, depth=True))


def _record(task: str, seed: int, out_dir: str) -> tuple[str, int, str | None]:
    """Runs the expert on (task, seed) in a worker; writes a temporary file when it succeeds."""
    from bench.sim.rollout import run_episode
    from bench.tasks.experts import ExpertPolicy

    suite: Suite = _WORKER["suite"]
    env = _WORKER["pool"].get(task)
    variant = Variant(
        f"{task}/{IN_DOMAIN}/train/{seed}",
        task,
        IN_DOMAIN,
        0,
        0,
        seed,
        {},
        suite.tasks[task].instruction,
    )
    rec = _Recorder()
    outcome = run_episode(env, ExpertPolicy(), variant, replan=1, observer=rec)
    if not outcome.success:
        return task, seed, None
    tmp = Path(out_dir) / task / f"ep_{seed}.h5.tmp-{os.getpid()}"
    write_episode(
        tmp,
        rec,
        task=task,
        seed=seed,
        instruction=variant.instruction,
        control_mode=suite.tasks[task].control_mode,
        suite_hash=suite.raw_hash,
    )
    return task, seed, str(tmp)


def write_episode(path: Path, rec: _Recorder, **attrs: Any) -> None:
    """Writes one episode (chunked, gzip-compressed uint8 images)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        for key, frames in rec.frames.items():
            arr = np.stack(frames)
            f.create_dataset(
                f"obs/{key}",
                data=arr,
                chunks=(1, *arr.shape[1:]),
                compression="gzip",
                compression_opts=4,
            )
        f.create_dataset("proprio", data=np.stack(rec.proprio))
        f.create_dataset("ee_pos", data=np.stack(rec.ee_pos))
        f.create_dataset("actions", data=np.stack(rec.actions))
        f.attrs.update({**attrs, "success": True, "format_version": FORMAT_VERSION})


def collect(
    suite_path: str | Path,
    episodes_per_task: int,
    out_dir: str | Path,
    workers: int = 1,
    tasks: list[str] | None = None,
    progress: bool = True,
) -> CollectReport:
    """Records successful expert demonstrations until each task has `episodes_per_task`.

    Resumable: episodes already on disk and seeds already known to fail are skipped; temporary
    files of an interrupted run are removed. Ends by (re)writing `meta.json`.
    """
    suite = load_suite(suite_path)
    out = Path(out_dir)
    tasks = tasks or list(suite.tasks)
    for t in tasks:
        if t not in suite.tasks:
            raise UserError(f"task {t!r} is not in suite {suite_path}")
        make_expert(t)  # UserError naming a task without a scripted expert, before any work
    report = CollectReport(out)
    start = time.perf_counter()
    todo = _plan(out, tasks, episodes_per_task, report)
    if sum(todo.values()):
        _run_collection(suite, out, todo, workers, progress, report)
    report.seconds = time.perf_counter() - start
    write_meta(out, suite)
    return report


def _plan(out: Path, tasks: list[str], n: int, report: CollectReport) -> dict[str, int]:
    todo = {}
    for task in tasks:
        d = out / task
        d.mkdir(parents=True, exist_ok=True)
        for tmp in d.glob("*.tmp-*"):
            tmp.unlink()
        have = len(list(d.glob("ep_*.h5")))
        report.kept[task] = have
        report.failed[task] = len(list(d.glob("failed_*")))
        todo[task] = max(0, n - have)
    return todo


def _seed_stream(suite: Suite, out: Path, task: str) -> Iterator[int]:
    """Training seeds in order, skipping those recorded or known to fail."""
    seed = suite.train_seed_start
    while True:
        d = out / task
        if not (d / f"ep_{seed}.h5").exists() and not (d / f"failed_{seed}").exists():
            yield seed
        seed += 1


def _run_collection(
    suite: Suite,
    out: Path,
    todo: dict[str, int],
    workers: int,
    progress: bool,
    report: CollectReport,
) -> None:
    from tqdm import tqdm

    bar = tqdm(total=sum(todo.values()), desc="collect", unit="demo", disable=not progress)
    streams = {t: _seed_stream(suite, out, t) for t in todo}
    need = dict(todo)
    if workers <= 1:  # in-process: no spawn cost, same code path per episode
        _init_worker(str(suite.path))
        for t in todo:
            while need[t] > 0:
                task, seed, tmp = _record(t, next(streams[t]), str(out))
                _accept(out, task, seed, tmp, need, report, bar)
        bar.close()
        return
    ctx = get_context("spawn")
    # Mesa lavapipe starts a rasteriser thread per core in every worker; share the cores instead.
    init_args = (str(suite.path), max(1, (os.cpu_count() or 1) // workers))
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=init_args
    ) as pool:
        inflight: set[Future] = set()
        pending = {t: 0 for t in todo}

        def submit() -> None:
            for t in todo:
                while need[t] - pending[t] > 0 and len(inflight) < 2 * max(1, workers):
                    inflight.add(pool.submit(_record, t, next(streams[t]), str(out)))
                    pending[t] += 1

        submit()
        while inflight:
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                inflight.discard(fut)
                task, seed, tmp = fut.result()
                pending[task] -= 1
                _accept(out, task, seed, tmp, need, report, bar)
            submit()
    bar.close()


def _accept(
    out: Path,
    task: str,
    seed: int,
    tmp: str | None,
    need: dict[str, int],
    report: CollectReport,
    bar: Any,
) -> None:
    """Renames a finished episode into place, or marks its seed as a failure."""
    if tmp is None:
        (out / task / f"failed_{seed}").touch()
        report.failed[task] += 1
        return
    if need[task] <= 0:  # more finished in flight than needed: keep exactly the request
        Path(tmp).unlink(missing_ok=True)
        return
    os.replace(tmp, out / task / f"ep_{seed}.h5")
    need[task] -= 1
    report.kept[task] += 1
    report.new[task] = report.new.get(task, 0) + 1
    bar.update(1)


# ---------------------------------------------------------------------------------------------
# Reading


def episode_files(data_dir: str | Path) -> list[Path]:
    """Every recorded episode, sorted by task then seed."""
    files = list(Path(data_dir).glob("*/ep_*.h5"))
    return sorted(files, key=lambda p: (p.parent.name, int(p.stem.split("_")[1])))


def episode_key(path: Path) -> str:
    """`<task>/ep_<seed>`, the key the teacher cache uses."""
    return f"{path.parent.name}/{path.stem}"


def read_episode(
    path: str | Path, images: bool = True, views: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """Loads one episode into memory: every stored image stream, or only `views`."""
    with h5py.File(path, "r") as f:
        ep = {k: f[k][()] for k in ("proprio", "ee_pos", "actions")}
        if images:
            ep.update({k: f[f"obs/{k}"][()] for k in f["obs"] if views is None or k in views})
        ep["attrs"] = dict(f.attrs)
    return ep


def split_of(index_in_task: int, episodes_in_task: int) -> str:
    """Every VAL_EVERY-th episode of a task is for validation; a task with fewer episodes (but
    at least two) gives its last one."""
    if episodes_in_task < VAL_EVERY:
        last = episodes_in_task >= 2 and index_in_task == episodes_in_task - 1
        return "val" if last else "train"
    return "val" if index_in_task % VAL_EVERY == VAL_EVERY - 1 else "train"


def split_files(data_dir: str | Path, split: str) -> list[Path]:
    """Episodes of a split; the split is by episode, never by frame."""
    if split not in ("train", "val", "all"):
        raise ValueError(f"split must be train, val or all, got {split!r}")
    files = episode_files(data_dir)
    per_task: dict[str, int] = {}
    for p in files:
        per_task[p.parent.name] = per_task.get(p.parent.name, 0) + 1
    out, count = [], {}
    for p in files:
        i = count[p.parent.name] = count.get(p.parent.name, -1) + 1
        if split == "all" or split_of(i, per_task[p.parent.name]) == split:
            out.append(p)
    return out


def write_meta(out: Path, suite: Suite) -> dict[str, Any]:
    """Statistics over the training split, resolution, hashes and versions."""
    files = episode_files(out)
    train = split_files(out, "train") or files
    proprio = [read_episode(p, images=False)["proprio"] for p in train]
    lengths = {
        episode_key(p): int(read_episode(p, images=False)["actions"].shape[0]) for p in files
    }
    allp = np.concatenate(proprio) if proprio else np.zeros((1, PROPRIO_DIM), np.float32)
    meta = {
        "format_version": FORMAT_VERSION,
        "suite": str(suite.path),
        "suite_hash": suite.raw_hash,
        "tasks": {
            t: {"instruction": s.instruction, "control_mode": s.control_mode}
            for t, s in suite.tasks.items()
        },
        "resolution": {n: [c.height, c.width] for n, c in suite.cameras.items()},
        "chunk": CHUNK,
        "action_low": [-1.0] * 4,
        "action_high": [1.0] * 4,
        "proprio_mean": allp.mean(0).tolist(),
        "proprio_std": np.maximum(allp.std(0), 1e-3).tolist(),
        "episodes": lengths,
        "dataset_hash": hashlib.sha256(json.dumps(lengths, sort_keys=True).encode()).hexdigest()[
            :16
        ],
        "versions": _versions(),
    }
    tmp = out / "meta.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, out / "meta.json")
    return meta


def load_meta(data_dir: str | Path) -> dict[str, Any]:
    path = Path(data_dir) / "meta.json"
    if not path.is_file():
        raise UserError(
            f"{path} is missing: collect the dataset first "
            f"(perturbation-suite collect SUITE --out {data_dir})"
        )
    return json.loads(path.read_text())


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("mani-skill", "sapien", "numpy", "h5py", "torch", "arps-bench"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


# ---------------------------------------------------------------------------------------------
# Training windows


class WindowDataset:
    """Training windows on the report's timeline (see docs/interfaces.md for the contract).

    Args:
        data_dir: a collected dataset.
        split: "train", "val" or "all".
        teacher: a teacher name or an object with `targets(episode_key, t)`; adds `teacher`.
        chunk: action chunk length.
    """

    def __init__(
        self, data_dir: str | Path, split: str = "train", teacher: Any = None, chunk: int = CHUNK
    ) -> None:
        self.data_dir, self.split, self.chunk = Path(data_dir), split, chunk
        self.meta = load_meta(data_dir)
        self.files = split_files(data_dir, split)
        if not self.files:
            raise UserError(f"{data_dir} has no episodes in split {split!r}")
        self.teacher = self._open_teacher(teacher)
        self._mean = np.asarray(self.meta["proprio_mean"], np.float32)
        self._std = np.asarray(self.meta["proprio_std"], np.float32)
        self._episodes: dict[int, dict[str, Any]] = {}
        self.index = [
            (i, t)
            for i, p in enumerate(self.files)
            for t in range(self.meta["episodes"][episode_key(p)])
        ]

    def _open_teacher(self, teacher: Any) -> Any:
        if teacher is None or teacher == "none":
            return None
        if isinstance(teacher, str):
            from bench.teachers.cache import TeacherCache

            return TeacherCache.open(self.data_dir, teacher)
        return teacher

    def __len__(self) -> int:
        return len(self.index)

    def episode(self, i: int) -> dict[str, Any]:
        if i not in self._episodes:
            self._episodes[i] = read_episode(self.files[i], views=VIEWS)  # no depth
        return self._episodes[i]

    def __getitem__(self, idx: int) -> dict[str, Any]:
        import torch

        i, t = self.index[idx]
        ep = self.episode(i)
        last = ep["proprio"].shape[0] - 1
        frames_idx, valid = sample_indices(t, last)
        frames = np.stack([ep["third_person"][frames_idx], ep["wrist"][frames_idx]], axis=1)
        actions, pad = _chunk(ep["actions"], t, self.chunk)
        item = {
            "frames": torch.from_numpy(frames),
            "frame_valid": torch.from_numpy(valid),
            "actions": torch.from_numpy(actions),
            "action_pad": torch.from_numpy(pad),
            "proprio": torch.from_numpy((ep["proprio"][t] - self._mean) / self._std),
            "instruction": str(ep["attrs"]["instruction"]),
            "task": str(ep["attrs"]["task"]),
            "episode": i,
            "t": t,
        }
        if self.teacher is not None:
            key = episode_key(self.files[i])
            item["teacher"] = torch.from_numpy(np.asarray(self.teacher.targets(key, t), np.float32))
        return item


def _chunk(actions: np.ndarray, t: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Actions t..t+n-1 (already in [-1, 1]); past the end the last action is repeated and the
    steps are marked as padding (losses ignore them)."""
    real = actions[t : t + n]
    out = np.repeat(real[-1:], n, axis=0).astype(np.float32)
    out[: len(real)] = real
    pad = np.ones(n, bool)
    pad[: len(real)] = False
    return out, pad
