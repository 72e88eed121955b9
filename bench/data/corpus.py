"""The pretraining corpus: video of the built-in tasks the evaluated suite does not hold.

`collect_corpus(OUT, profile, suite)` records episodes of every built-in task with a scripted
expert except the evaluated suite's (`suites/quick_push.yaml`: the seven other than PushCube),
under visual randomisation clear of every level of that suite (`bench.data.corpus_recipe`),
until the corpus holds the recipe's number of camera frames. Episode i is a pure function of the
recipe and i: its task (round robin), its source (the expert, the expert with action noise, or
exploratory motion), its scene and its environment seed (`seed_start + i`), so a resumed
collection records the same episodes as an uninterrupted one.

Layout (the demonstrations', so teachers train on it as on any dataset: docs/data.md):

```
OUT/
  corpus.json               the recipe the directory was started with (another is refused)
  meta.json                 written at the end: recipe, sizes, content hash, every record
  PickCube-v1/ep_<i>.h5     one episode: obs/third_person, obs/wrist, proprio, ee_pos, actions,
                            privileged/obj_pose, privileged/goal_pose; attrs: `record` (JSON:
                            task, source, seed and every randomised value), content hash
  PickCube-v1/error_<i>.json  an episode the simulator failed on (skipped on rerun)
```

Episodes are written to a temporary name and renamed, as they finish: a killed collection keeps
every finished episode, and the next run records only what is missing.
"""

from __future__ import annotations

import gc
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from bench.core.errors import UserError
from bench.core.files import atomic_write_text
from bench.core.paths import REPO
from bench.core.versions import package_versions
from bench.core.vocabulary import COMPOSITE, VIEWS
from bench.data.collect import Recorder, write_episode
from bench.data.corpus_recipe import (
    SOURCES,
    CorpusRecipe,
    Exclusion,
    check_recipe,
    exclusion_of,
    recipe_for,
    sample_scene,
    violations,
)
from bench.data.episodes import FORMAT_VERSION, episode_files, episode_key, load_meta
from bench.suite import Suite, TaskSpec, Variant, load_suite

DEFAULT_SUITE = REPO / "suites" / "quick_push.yaml"
CORPUS_FILE = "corpus.json"
KIND = "corpus"


@dataclass
class CorpusReport:
    """What a corpus collection did."""

    out_dir: Path
    episodes: int = 0
    new: int = 0
    errors: int = 0
    frames: int = 0
    new_frames: int = 0
    target: int = 0
    seconds: float = 0.0
    per_task: dict[str, int] = field(default_factory=dict)

    def summary(self) -> str:
        rate = f", {self.new_frames / self.seconds:.1f} frames/s" if self.seconds else ""
        return (
            f"corpus {self.out_dir}: {self.episodes} episodes ({self.new} new, {self.errors} "
            f"simulator errors), {self.frames} camera frames (target {self.target}) in "
            f"{self.seconds:.1f}s{rate}"
        )


def corpus_tasks(suite: Suite) -> list[str]:
    """The built-in tasks with a scripted expert that the evaluated suite does not hold."""
    from bench.tasks.maniskill import BUILTIN

    return [a.env_id for a in BUILTIN if a.expert is not None and a.env_id not in suite.tasks]


def corpus_suite(evaluated: Suite, tasks: list[str]) -> Suite:
    """A suite of the corpus tasks with the evaluated suite's cameras (no categories)."""
    from bench.tasks import get_adapter

    specs = {}
    for task in tasks:
        a = get_adapter(task)
        specs[task] = TaskSpec(task, a.instruction, a.max_episode_steps, "pd_ee_delta_pos",
                               dict(a.language_bank), a)  # fmt: skip
    return Suite(evaluated.path, f"corpus-{evaluated.name}", "pretraining corpus", 0,
                 evaluated.cameras, specs, 1, 0, 0, {})  # fmt: skip


def plan(
    recipe: CorpusRecipe, tasks: list[str], index: int
) -> tuple[str, str, np.random.Generator]:
    """(task, source, the episode's generator) of episode `index`."""
    rng = np.random.default_rng([recipe.seed, index])
    kinds = [k for k, _ in recipe.sources]
    shares = np.array([s for _, s in recipe.sources], float)
    source = kinds[int(rng.choice(len(kinds), p=shares / shares.sum()))]
    return tasks[index % len(tasks)], source, rng


def collect_corpus(
    out_dir: str | Path,
    profile: str = "quick",
    suite_path: str | Path = DEFAULT_SUITE,
    *,
    recipe: CorpusRecipe | None = None,
    demos: str | Path | None = None,
    render_threads: int | None = None,
    progress: bool = True,
) -> CorpusReport:
    """Records the corpus of `profile` (or `recipe`) for the evaluated suite into `out_dir`;
    resumable. `demos` names the demonstrations the corpus is sized against (their frame count
    and the ratio go into meta.json). Returns what was done."""
    if render_threads:  # before the first scene creates the renderer
        os.environ.setdefault("LP_NUM_THREADS", str(render_threads))
    recipe = recipe or recipe_for(profile)
    _check_recipe_values(recipe)
    evaluated = load_suite(suite_path)
    tasks = corpus_tasks(evaluated)
    if not tasks:
        raise UserError(f"{suite_path}: the suite holds every built-in task: no corpus task left")
    exclusion = exclusion_of(evaluated, recipe)
    check_recipe(exclusion)
    out = Path(out_dir)
    header = _start(out, profile, recipe, evaluated, tasks)
    report = CorpusReport(out, target=recipe.frames)
    start = time.perf_counter()
    done = _recorded(out, tasks)
    _run(out, recipe, evaluated, tasks, exclusion, done, report, progress)
    report.seconds = time.perf_counter() - start
    write_corpus_meta(out, header, exclusion, demos)
    return report


def _check_recipe_values(recipe: CorpusRecipe) -> None:
    if recipe.frames < 1 or recipe.max_steps < 1 or recipe.explore_steps < 1:
        raise UserError("corpus recipe: frames, max_steps and explore_steps must be >= 1")
    unknown = [k for k, _ in recipe.sources if k not in SOURCES]
    if unknown or not recipe.sources or any(s < 0 for _, s in recipe.sources):
        raise UserError(f"corpus recipe: sources: expected shares >= 0 of {', '.join(SOURCES)}")


def _start(out: Path, profile: str, recipe: CorpusRecipe, suite: Suite, tasks: list[str]) -> dict:
    """Writes (or checks) OUT/corpus.json; removes the temporary files of a killed run."""
    header = {
        "kind": KIND, "profile": profile, "recipe": recipe.to_dict(),
        "recipe_hash": recipe.hash(), "excluded_suite": str(suite.path),
        "excluded_suite_hash": suite.raw_hash, "excluded_tasks": sorted(suite.tasks),
        "tasks": tasks, "resolution": {n: [c.height, c.width] for n, c in suite.cameras.items()},
    }  # fmt: skip
    path = out / CORPUS_FILE
    if path.is_file():
        old = json.loads(path.read_text())
        for name in ("recipe_hash", "excluded_suite_hash", "resolution"):
            if old.get(name) != header[name]:
                raise UserError(
                    f"{path}: this corpus was started with {name} {old.get(name)}, this "
                    f"collection asks for {header[name]}: collect into a new directory"
                )
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(header, indent=1))
    for tmp in out.glob("*/*.tmp-*"):
        tmp.unlink()
    return header


def _recorded(out: Path, tasks: list[str]) -> dict[int, int]:
    """index -> camera frames of every finished episode (0 for one the simulator failed on)."""
    done: dict[int, int] = {}
    for task in tasks:
        for marker in (out / task).glob("error_*.json"):
            done[int(marker.stem.split("_")[1])] = 0
    for path in episode_files(out):
        with h5py.File(path, "r") as f:
            done[int(f.attrs["index"])] = int(f.attrs["frames"])
    return done


def _run(out, recipe, evaluated, tasks, exclusion, done, report, progress) -> None:
    """Episodes in index order until the finished ones hold `recipe.frames` camera frames."""
    from tqdm import tqdm

    from bench.sim.env import EnvPool, check_robots

    suite = corpus_suite(evaluated, tasks)
    check_robots(suite)
    # ManiSkill collects garbage at every scene rebuild (one per episode here); the long-lived
    # objects of the libraries need not be scanned each time.
    gc.freeze()
    pool: EnvPool | None = None
    bar = tqdm(total=recipe.frames, desc="corpus", unit="frame", disable=not progress)
    index = 0
    try:
        while report.frames < recipe.frames:
            if index not in done:
                pool = pool or EnvPool(suite, depth=False)
                done[index] = _episode(out, pool, suite, recipe, tasks, exclusion, index, report)
            task = tasks[index % len(tasks)]
            report.per_task[task] = report.per_task.get(task, 0) + done[index]
            report.frames += done[index]
            report.episodes += done[index] > 0
            bar.update(done[index])
            index += 1
    finally:
        bar.close()
        if pool is not None:
            pool.close()


def _episode(out, pool, suite, recipe, tasks, exclusion, index, report) -> int:
    """Records episode `index`; returns its camera frames (0 when the simulator failed)."""
    task, source, rng = plan(recipe, tasks, index)
    scene = sample_scene(rng, recipe, exclusion)
    record = {"index": index, "task": task, "source": source, "seed": recipe.seed_start + index,
              "scene": scene}  # fmt: skip
    problems = violations(record, exclusion)
    if problems:  # sampled clear by construction: a failure here is a bug, never recorded
        raise UserError("corpus: " + "; ".join(problems))
    start = time.perf_counter()
    try:
        rec, extra = _roll_out(pool.get(task), suite, recipe, record, rng)
    except Exception as err:  # the simulator (a distractor with no free spot, a solver error)
        marker = out / task / f"error_{index}.json"
        marker.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(marker, json.dumps({**record, "error": f"{type(err).__name__}: {err}"}))
        report.errors += 1
        return 0
    record.update(extra)
    frames = len(rec.frames["third_person"]) * len(VIEWS)
    _write(out, task, index, rec, record, frames, time.perf_counter() - start, suite)
    report.new += 1
    report.new_frames += frames
    return frames


def _roll_out(env, suite, recipe, record, rng) -> tuple[Recorder, dict[str, Any]]:
    """One episode from reset to its end, every frame recorded."""
    from bench.data.corpus_sources import make_source

    task, kind = record["task"], record["source"]
    params = {k: v for k, v in record["scene"].items() if v}
    index, instruction = record["index"], suite.tasks[task].instruction
    variant = Variant(f"{task}/{KIND}/L0/{index:06d}", task, COMPOSITE, 0, index, record["seed"],
                      params, instruction)  # fmt: skip
    env.reset(variant)
    policy, drawn = make_source(kind, task, rng, recipe)
    limit = recipe.explore_steps if kind == "explore" else min(recipe.max_steps, env.max_steps)
    rec = Recorder(depth=False)
    obs = env.observe(render=True, privileged=True)
    rec.on_query(0, obs, np.zeros((1, 4)), None)
    success, steps = False, 0
    for steps in range(1, limit + 1):
        action = np.asarray(policy.step(obs.privileged), np.float32)
        result = env.step(action)
        obs = env.observe(render=True, privileged=True)
        rec.on_step(steps, obs, action, result.success)
        success = success or result.success
        if kind != "explore" and result.success:
            break
    return rec, {**drawn, "steps": steps, "success": bool(success)}


def content_hash(rec: Recorder) -> str:
    """sha256 of an episode's images and actions (what a teacher trains on)."""
    digest = hashlib.sha256()
    for view in VIEWS:
        digest.update(np.ascontiguousarray(np.stack(rec.frames[view])).tobytes())
    digest.update(np.ascontiguousarray(np.stack(rec.actions)).tobytes())
    return digest.hexdigest()


def _write(out, task, index, rec, record, frames, wall_s, suite) -> None:
    tmp = out / task / f"ep_{index}.h5.tmp-{os.getpid()}"
    write_episode(
        tmp, rec, task=task, seed=record["seed"], index=index, source=record["source"],
        instruction=suite.tasks[task].instruction, control_mode=suite.tasks[task].control_mode,
        success=record["success"], record=json.dumps(record, sort_keys=True), frames=frames,
        content_sha256=content_hash(rec), wall_s=round(wall_s, 3),
    )  # fmt: skip
    os.replace(tmp, out / task / f"ep_{index}.h5")


def write_corpus_meta(
    out: Path, header: dict, exclusion: Exclusion, demos: str | Path | None = None
) -> dict[str, Any]:
    """OUT/meta.json: the recipe, sizes (camera frames per task and source), every episode's
    record, the exclusion check and the content hash."""
    episodes, records, hashes, wall = {}, {}, [], 0.0
    for path in episode_files(out):
        with h5py.File(path, "r") as f:
            key = episode_key(path)
            records[key] = json.loads(f.attrs["record"])
            episodes[key] = int(f["actions"].shape[0])
            hashes.append((key, str(f.attrs["content_sha256"]), records[key]))
            wall += float(f.attrs.get("wall_s", 0.0))
    problems = [p for r in records.values() for p in violations(r, exclusion)]
    if problems:
        raise UserError(f"{out}: corpus episodes coincide with the evaluated suite: {problems[:3]}")
    frames = {key: (n + 1) * len(VIEWS) for key, n in episodes.items()}
    total = sum(frames.values())
    blob = json.dumps({"recipe": header["recipe_hash"], "episodes": hashes}, sort_keys=True)
    meta = {
        **header, "format_version": FORMAT_VERSION, "complete": total >= header["recipe"]["frames"],
        "episodes": episodes, "records": records,
        "frames": {"total": total, "formula": "sum over episodes of (T+1) x 2 cameras",
                   "per_task": _sums(frames, records, "task"),
                   "per_source": _sums(frames, records, "source")},
        "errors": sorted(str(p.relative_to(out)) for p in out.glob("*/error_*.json")),
        "exclusion": {"episodes_checked": len(records), "violations": 0,
                      "rule": "bench.data.corpus_recipe (docs/teachers.md, the corpus)"},
        "recording_seconds": round(wall, 1),
        "frames_per_second": round(total / wall, 2) if wall else None,
        "reference": _reference(demos, total),
        "dataset_hash": hashlib.sha256(blob.encode()).hexdigest()[:16],
        "versions": dict(package_versions(("mani-skill", "sapien", "numpy", "h5py",
                                           "arps-bench"))),
    }  # fmt: skip
    atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
    return meta


def _sums(frames: dict[str, int], records: dict[str, dict], field_: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for key, n in frames.items():
        out[records[key][field_]] = out.get(records[key][field_], 0) + n
    return dict(sorted(out.items()))


def dataset_frames(data_dir: str | Path) -> int:
    """Camera frames of a dataset, counted as `collect` records them: episodes x (T+1) x 2."""
    meta = load_meta(data_dir)
    return sum((int(n) + 1) * len(VIEWS) for n in meta["episodes"].values())


def _reference(demos: str | Path | None, total: int) -> dict[str, Any] | None:
    if demos is None:
        return None
    frames = dataset_frames(demos)
    meta = load_meta(demos)
    return {"demos": str(demos), "demos_episodes": len(meta["episodes"]),
            "demos_frames": frames, "demos_suite_hash": meta.get("suite_hash"),
            "ratio": round(total / frames, 2)}  # fmt: skip


def load_corpus(data_dir: str | Path) -> dict[str, Any]:
    """meta.json of a finished corpus; a UserError saying what to run when there is none."""
    path = Path(data_dir) / "meta.json"
    if not path.is_file() or json.loads(path.read_text()).get("kind") != KIND:
        raise UserError(
            f"{data_dir} is no finished pretraining corpus (no meta.json of kind corpus): record "
            f"it with `perturbation-suite corpus {data_dir}`"
        )
    meta = json.loads(path.read_text())
    if not meta.get("complete"):
        command = f"perturbation-suite corpus {data_dir} --profile {meta.get('profile')}"
        raise UserError(f"{path}: the corpus is incomplete: resume it with `{command}`")
    return meta
