"""Collection: the scripted experts record demonstrations into a dataset directory.

One HDF5 file per episode at `DIR/<task>/ep_<seed>.h5`, written to a temporary name and renamed,
so a killed collection never leaves a half-written episode; seeds on which the expert failed are
marked `DIR/<task>/failed_<seed>` and skipped on rerun. `DIR/meta.json` (written last) describes
the dataset: suite hash, resolution, statistics of the training split, library versions, dataset
hash. See docs/data.md.

In tasks whose success needs the robot or object at rest (`TaskAdapter.success_at_rest`), the
robot holds still for `hold_steps` more recorded steps after the expert's first success
(`hold_action`). Without them the demonstration ends at the first successful step, and every
action chunk that reaches past it is padding the loss ignores: a policy queried a few steps
before the goal executes actions nobody taught it and carries the cube through the goal without
stopping, the commonest PickCube failure. Where success is a threshold crossed in motion
(PushCube) the demonstration still ends at the crossing: a recorded stop there taught policies
to stop short of the goal. docs/data.md and docs/models.md have the measurements.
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

from bench.core.errors import UserError, choices_hint
from bench.core.files import atomic_write_text
from bench.core.versions import package_versions
from bench.core.vocabulary import CHUNK, IN_DOMAIN, PROPRIO_DIM, REPLAN
from bench.data.episodes import FORMAT_VERSION, episode_files, episode_key, read_episode
from bench.data.splits import split_files
from bench.policies.expert import ExpertPolicy
from bench.policies.protocol import Observation
from bench.suite import Suite, Variant, load_suite
from bench.tasks import make_expert

HOLD_STEPS = 2 * REPLAN  # two replans at the default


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


class Recorder:
    """Observer that keeps every frame, proprio and action of an episode."""

    every_frame = True

    def __init__(self, depth: bool = True) -> None:
        views = ("third_person", "wrist", *(("third_person_depth",) if depth else ()))
        self.frames: dict[str, list[np.ndarray]] = {view: [] for view in views}
        self.proprio: list[np.ndarray] = []
        self.ee_pos: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.poses: dict[str, list[np.ndarray]] = {"obj_pose": [], "goal_pose": []}

    def _keep(self, obs: Observation) -> None:
        for key in self.frames:
            self.frames[key].append(obs.images[key])
        self.proprio.append(obs.proprio)
        state = obs.privileged
        self.ee_pos.append(state["tcp_pos"].astype(np.float32))
        # The object's and the goal's poses (position, wxyz quaternion), for probes of what a
        # representation reads of the scene; never an input of a policy.
        for name, part in (("obj_pose", "obj"), ("goal_pose", "goal")):
            if f"{part}_pos" in state:
                pose = np.concatenate([state[f"{part}_pos"], state[f"{part}_quat"]])
                self.poses[name].append(pose.astype(np.float32))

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


def _init_worker(
    suite_path: str, render_threads: int | None = None, hold_steps: int = HOLD_STEPS
) -> None:
    if render_threads is not None:  # before the first scene creates the renderer
        os.environ.setdefault("LP_NUM_THREADS", str(render_threads))
    import torch

    from bench.sim.env import EnvPool

    torch.set_num_threads(1)
    suite = load_suite(suite_path)
    _WORKER.update(suite=suite, pool=EnvPool(suite, depth=True), hold_steps=hold_steps)


def _record(task: str, seed: int, out_dir: str) -> tuple[str, int, str | None]:
    """Runs the expert on (task, seed) in a worker; writes a temporary file when it succeeds."""
    from bench.sim.rollout import run_episode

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
    rec = Recorder()
    outcome = run_episode(env, ExpertPolicy(), variant, replan=1, observer=rec)
    if not outcome.success:
        return task, seed, None
    hold_steps = int(_WORKER["hold_steps"])
    spec = suite.tasks[task]
    held = _hold(env, rec, spec.control_mode, hold_steps if spec.adapter.success_at_rest else 0)
    tmp = Path(out_dir) / task / f"ep_{seed}.h5.tmp-{os.getpid()}"
    write_episode(
        tmp,
        rec,
        task=task,
        seed=seed,
        instruction=variant.instruction,
        control_mode=suite.tasks[task].control_mode,
        suite_hash=suite.raw_hash,
        success_step=outcome.steps,
        hold_steps=hold_steps,
        success_held=held,
    )
    return task, seed, str(tmp)


def _hold(env: Any, rec: Recorder, control_mode: str, steps: int) -> bool:
    """Records `steps` more steps of holding still after the first success; whether the task
    still counts as solved at the end."""
    if steps <= 0:
        return True
    action = hold_action(control_mode, rec.actions[-1])
    success = True
    for _ in range(steps):
        success = env.step(action).success
        obs = env.observe(render=True, privileged=True)
        rec.on_step(len(rec.actions) + 1, obs, action, success)
    return success


def hold_action(control_mode: str, last: np.ndarray) -> np.ndarray:
    """The controller's "stay where you are": no motion with the gripper as it was for delta
    controllers (`pd_ee_delta_pos`, `pd_joint_delta_pos`, ...), the last target again for
    absolute ones. The experts' own continuation is not a hold: a pushing expert keeps pushing
    a cube that already reached its goal past it."""
    if "delta" in control_mode:
        action = np.zeros_like(last)
        action[-1] = last[-1]
        return action
    return np.array(last, copy=True)


def write_episode(path: Path, rec: Recorder, **attrs: Any) -> None:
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
        for name, poses in rec.poses.items():
            if poses:
                f.create_dataset(f"privileged/{name}", data=np.stack(poses))
        f.attrs.update({"success": True, **attrs, "format_version": FORMAT_VERSION})


def collect(
    suite_path: str | Path,
    episodes_per_task: int,
    out_dir: str | Path,
    workers: int = 1,
    tasks: list[str] | None = None,
    progress: bool = True,
    hold_steps: int = HOLD_STEPS,
) -> CollectReport:
    """Records successful expert demonstrations until each task has `episodes_per_task`.

    Resumable: episodes already on disk and seeds already known to fail are skipped; temporary
    files of an interrupted run are removed. Ends by (re)writing `meta.json`. A directory
    recorded with another `hold_steps` is refused rather than mixed.
    """
    from bench.sim.env import check_robots

    if hold_steps < 0:
        raise UserError(f"hold_steps: expected an integer >= 0, got {hold_steps}")
    suite = load_suite(suite_path)
    out = Path(out_dir)
    _check_hold(out, hold_steps)
    tasks = tasks or list(suite.tasks)
    for t in tasks:
        if t not in suite.tasks:
            hint = choices_hint(t, suite.tasks)
            raise UserError(f"task {t!r} is not in suite {suite_path}{hint}")
        make_expert(t)  # UserError naming a task without a scripted expert, before any work
    check_robots(suite, tasks)
    report = CollectReport(out)
    start = time.perf_counter()
    todo = _plan(out, tasks, episodes_per_task, report)
    if sum(todo.values()):
        _run_collection(suite, out, todo, workers, progress, report, hold_steps)
    report.seconds = time.perf_counter() - start
    write_meta(out, suite)
    return report


def _recorded_hold_steps(files: list[Path]) -> int | None:
    """The `hold_steps` the episodes were recorded with (0 before holds existed), or None."""
    if not files:
        return None
    with h5py.File(files[0], "r") as f:
        return int(f.attrs.get("hold_steps", 0))


def _check_hold(out: Path, hold_steps: int) -> None:
    """UserError when episodes already in `out` were recorded with another `hold_steps`."""
    have = _recorded_hold_steps(episode_files(out) if out.is_dir() else [])
    if have is not None and have != hold_steps:
        raise UserError(
            f"{out}: its episodes were recorded with hold_steps={have}, this collection asks "
            f"for {hold_steps}; collect into a new directory or pass --hold-steps {have}"
        )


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
    hold_steps: int,
) -> None:
    from tqdm import tqdm

    bar = tqdm(total=sum(todo.values()), desc="collect", unit="demo", disable=not progress)
    streams = {t: _seed_stream(suite, out, t) for t in todo}
    need = dict(todo)
    if workers <= 1:  # in-process: no spawn cost, same code path per episode
        _init_worker(str(suite.path), hold_steps=hold_steps)
        for t in todo:
            while need[t] > 0:
                task, seed, tmp = _record(t, next(streams[t]), str(out))
                _accept(out, task, seed, tmp, need, report, bar)
        bar.close()
        return
    ctx = get_context("spawn")
    # Mesa lavapipe starts a rasteriser thread per core in every worker; share the cores instead.
    init_args = (str(suite.path), max(1, (os.cpu_count() or 1) // workers), hold_steps)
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


def write_meta(out: Path, suite: Suite) -> dict[str, Any]:
    """Statistics over the training split, resolution, hashes and versions."""
    files = episode_files(out)
    train = split_files(out, "train") or files
    proprio = [read_episode(p, images=False)["proprio"] for p in train]
    lengths, success_steps = {}, {}
    for p in files:
        ep = read_episode(p, images=False)
        lengths[episode_key(p)] = steps = int(ep["actions"].shape[0])
        success_steps[episode_key(p)] = int(ep["attrs"].get("success_step", steps))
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
        "hold_steps": _recorded_hold_steps(files) or 0,
        "action_low": [-1.0] * 4,
        "action_high": [1.0] * 4,
        "proprio_mean": allp.mean(0).tolist(),
        "proprio_std": np.maximum(allp.std(0), 1e-3).tolist(),
        "episodes": lengths,
        "success_steps": success_steps,
        "dataset_hash": hashlib.sha256(json.dumps(lengths, sort_keys=True).encode()).hexdigest()[
            :16
        ],
        "versions": _versions(),
    }
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
    return meta


def _versions() -> dict[str, str]:
    return dict(package_versions(("mani-skill", "sapien", "numpy", "h5py", "torch", "arps-bench")))


def expert_success(suite_path: str, seeds: int, tasks: list[str] | None = None) -> list[dict]:
    """Runs each task's expert on `seeds` in-domain episodes; success rate and lengths."""
    from bench.sim.env import SuiteEnv
    from bench.sim.rollout import run_episode

    suite = load_suite(suite_path)
    tasks = tasks or list(suite.tasks)
    for task in tasks:
        if task not in suite.tasks:
            hint = choices_hint(task, suite.tasks)
            raise UserError(f"task {task!r} is not in suite {suite_path}{hint}")
        make_expert(task)  # UserError naming a task without an expert, before any episode
    rows = []
    for task in tasks:
        env, policy = SuiteEnv(suite, task), ExpertPolicy()
        start, outcomes = time.perf_counter(), []
        for k in range(seeds):
            seed = suite.in_domain_seed_start + k
            v = Variant(f"{task}/{IN_DOMAIN}/L0/{k:03d}", task, IN_DOMAIN, 0, k, seed, {}, "")
            outcomes.append(run_episode(env, policy, v, replan=1))
        env.close()
        wins = sum(bool(o.success) for o in outcomes)
        rows.append(
            {
                "task": task,
                "episodes": seeds,
                "successes": wins,
                "success_rate": wins / seeds,
                "mean_steps": sum(o.steps for o in outcomes) / seeds,
                # The longest success: how short a suite's `max_episode_steps` may be.
                "max_steps_success": max((o.steps for o in outcomes if o.success), default=0),
                "errors": sum(o.error is not None for o in outcomes),
                "seconds_per_episode": (time.perf_counter() - start) / seeds,
            }
        )
    return rows
