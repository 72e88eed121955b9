"""The job graph of an ablation grid: which jobs exist, what each depends on, and whether its
output already exists.

A grid expands into six kinds of job: `collect` (scripted-expert demonstrations), `corpus` (the
pretraining corpus of the broad teachers, kept clear of the suite), `teacher` (train an offline
teacher on the demonstrations, or a broad one on the corpus), `cache` (the teacher's field cache
on the demonstrations), `train` (one row at one seed) and `eval` (one trained row, or an untrained
reference, on the suite). Every job is keyed
by a hash of its resolved inputs, chained through its dependencies' keys: the suite, the
demonstration count, the resolved training configuration, the evaluation options and the source
code of the part that runs it. Changing one axis value therefore changes the keys of exactly the
jobs that depend on it, and every other job keeps its key and its output.

When a job finishes, the orchestrator writes a ledger record (`<dir>/jobs/<key>.json`, atomically)
next to its output: its inputs, result and timings. The outputs' own markers (`meta.json` of the
demonstrations, `DONE` in a checkpoint, the store's run status) decide whether a job is cached;
the ledger explains why a job will run again ("inputs changed: ...").
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from bench.core.errors import ConfigError, UserError
from bench.core.files import atomic_write_text, canonical_json
from bench.core.vocabulary import BROAD_TEACHERS, MINI_TEACHERS
from bench.orchestrate.grid import SWITCHES, Grid, Row
from bench.tracking.base import TrackingOptions, WandbSettings

KINDS = ("collect", "corpus", "teacher", "cache", "train", "eval")
KEY_CHARS = 16  # hex characters of a job key (64 bits)
# Kinds whose output follows the host's floating-point kernels (teacher and policy training,
# the teacher's inference into the cache): their key holds the host class, so a cache never
# crosses host classes (docs/orchestration.md, "Hosts"). The evaluation of a trained row holds
# it too (a checkpoint's actions differ in their last digits between kernel sets); collection
# and the scripted and random policies run no torch model and gave the same episodes on every
# host measured: their keys hold none.
HOST_BOUND = ("teacher", "cache", "train")


@dataclass(frozen=True)
class Job:
    """One unit of work with its resolved inputs; picklable and JSON-serialisable."""

    key: str
    """Hash of (kind, inputs); names the job's ledger record and output directory."""
    kind: str
    """One of KINDS."""
    slot: str
    """Identity that survives input changes, e.g. `train/states_16/s0`; the ledger of the same
    slot under another key says which inputs changed."""
    label: str
    """Short human-readable name for the progress view, e.g. `train states_16 s0`."""
    inputs: dict[str, Any]
    """Everything the output depends on (hashed into the key)."""
    params: dict[str, Any]
    """What the runner needs to do the work: absolute paths, names, options."""
    deps: tuple[str, ...]
    """Keys of the jobs that must finish first."""
    output: str
    """Where the output lives (a directory, or the results directory for evaluations)."""
    ledger_dir: str
    """Directory of this job's ledger record."""
    cpus: int = 1
    """CPU cores the job uses (Ray resource request)."""
    gpus: float = 0.0
    """GPUs the job requests from Ray (`--gpus-per-train` for teacher, cache and training jobs,
    a fraction shares one GPU; 0: none). Not an input: it changes no key."""
    base_key: str = ""
    """The key without the host class (HOST_BOUND kinds): the same work on any host. Equal to
    `key` for kinds whose output does not depend on the host, and to the key a job recorded
    before host classes were part of keys had."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Probe:
    """What a backend found at a job's output."""

    state: str
    """`done` (complete output), `partial` (a resumable start) or `missing`."""
    detail: str = ""
    """Where the output is, or what was found (e.g. `12 episodes recorded`)."""


class Backend(Protocol):
    """What the orchestrator needs from the code that does the work (bench.orchestrate.runners)."""

    def suite_hash(self, suite: Path) -> str:
        """Hash of the suite's content."""
        ...

    def code_version(self, kind: str) -> str:
        """Hash of the source code that a job of `kind` runs."""
        ...

    def resolve_train(self, profile: str, config: dict[str, Any]) -> tuple[dict[str, Any], str]:
        """The fully resolved training configuration of (profile, switches) and its hash."""
        ...

    def host_class(self, threads: int) -> dict[str, Any]:
        """This machine's host class for jobs of `threads` threads (bench.core.host)."""
        ...

    def probe(self, job: Job) -> Probe:
        """Whether the job's output exists (called in the orchestrator, cheap)."""
        ...

    def run(self, job: Job) -> dict[str, Any]:
        """Does the job's work (called in a worker); returns what the ledger records."""
        ...


# ---------------------------------------------------------------------------------------------
# Hashing.


def job_key(kind: str, inputs: Mapping[str, Any]) -> str:
    text = canonical_json({"kind": kind, "inputs": inputs}, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_CHARS]


def flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings as one mapping of dotted paths (for explaining what changed)."""
    if not isinstance(data, Mapping):
        return {prefix: data}
    out: dict[str, Any] = {}
    for key, value in data.items():
        out.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def changed_inputs(old: Mapping[str, Any], new: Mapping[str, Any], limit: int = 3) -> str:
    """`a: 1 -> 2, b: x -> y` for the first `limit` differing fields."""
    old_flat, new_flat = flatten(old), flatten(new)
    diffs = [
        f"{k}: {_short(old_flat.get(k, '<unset>'))} -> {_short(new_flat.get(k, '<unset>'))}"
        for k in sorted(set(old_flat) | set(new_flat))
        if old_flat.get(k, "<unset>") != new_flat.get(k, "<unset>")
    ]
    more = f" (+{len(diffs) - limit} more)" if len(diffs) > limit else ""
    return ", ".join(diffs[:limit]) + more


def _short(value: Any) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else value
    return text if len(text) <= 24 else text[:21] + "..."


# ---------------------------------------------------------------------------------------------
# The ledger: one JSON record per finished job, written atomically.


class Ledger:
    """Finished-job records under one directory (`<dir>/<key>.json`)."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.dir = Path(directory)

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        try:
            return json.loads(self.path(key).read_text())
        except (OSError, ValueError):
            return None  # absent, or a torn file from a crash: treated as not recorded

    def record(self, job: Job, result: Mapping[str, Any], started: float, finished: float) -> None:
        """Writes the job's record atomically (temporary file, fsync, rename)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        record = {
            "key": job.key, "base_key": job.base_key or job.key, "kind": job.kind,
            "slot": job.slot, "label": job.label, "inputs": job.inputs, "deps": list(job.deps),
            "output": job.output,
            "result": dict(result), "host": job.params.get("host_class"),
            "started_at": started, "finished_at": finished,
            "wall_s": round(finished - started, 3),
        }  # fmt: skip
        text = json.dumps(record, indent=1, sort_keys=True, default=str)
        atomic_write_text(self.path(job.key), text, fsync=True)

    def previous(self, slot: str, exclude_key: str) -> dict[str, Any] | None:
        """The most recent record of the same slot under another key, if any."""
        best: dict[str, Any] | None = None
        if not self.dir.is_dir():
            return None
        for path in self.dir.glob("*.json"):
            if path.stem == exclude_key:
                continue
            rec = self.get(path.stem)
            if rec and rec.get("slot") == slot:
                if best is None or rec.get("finished_at", 0) > best.get("finished_at", 0):
                    best = rec
        return best


# ---------------------------------------------------------------------------------------------
# Expanding a grid into jobs.


@dataclass
class Layout:
    """Where a grid run keeps its artefacts and results."""

    work: Path
    """Artefacts: demonstrations, teachers, checkpoints, job ledgers and logs."""
    results: Path
    """The results store and the evaluation jobs' ledger."""

    def __post_init__(self) -> None:
        self.work, self.results = Path(self.work).resolve(), Path(self.results).resolve()

    @property
    def work_ledger(self) -> Ledger:
        return Ledger(self.work / "jobs")

    @property
    def results_ledger(self) -> Ledger:
        return Ledger(self.results / "jobs")

    def log_path(self, job: Job) -> Path:
        return self.work / "logs" / f"{job.slot.replace('/', '_')}-{job.key}.log"


@dataclass
class JobGraph:
    """The jobs of a grid run in dependency order, and which eval job serves which row."""

    jobs: dict[str, Job] = field(default_factory=dict)
    """key -> job, dependencies before dependents."""
    evals: list[tuple[Row, int | None, str]] = field(default_factory=list)
    """(row, seed, eval job key) for every evaluated row and seed."""
    suite: Path | None = None
    profile: str = ""
    host: dict[str, Any] = field(default_factory=dict)
    """The host class this run's teacher, cache and training jobs run on (bench.core.host)."""
    eval_host: dict[str, Any] = field(default_factory=dict)
    """The host class of its evaluations of trained rows (one thread a rollout worker)."""
    crossings: list[Crossing] = field(default_factory=list)
    """Finished jobs of another host class this plan found for its host-bound jobs."""

    def add(self, job: Job) -> Job:
        """Adds a job unless one with the same key exists (identical work is done once)."""
        return self.jobs.setdefault(job.key, job)

    def dependents(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {k: [] for k in self.jobs}
        for job in self.jobs.values():
            for dep in job.deps:
                out[dep].append(job.key)
        return out


@dataclass(frozen=True)
class Crossing:
    """A host-bound job with finished output of the same work (`base_key`) from another host
    class: retrained here (the default) or reused (`--reuse-other-hosts`)."""

    job: Job
    """The job of this host class."""
    found: Job
    """The finished job of the other class (its key, output and ledger record)."""
    host: str
    """The other class in words (`unknown` for a job recorded before host classes were)."""
    reused: bool
    """Whether the plan uses `found` in place of `job`."""


@dataclass
class PlanSettings:
    """Resolved settings of one grid run."""

    grid: Grid
    profile: str
    suite: Path
    layout: Layout
    threads: int = 1
    """Torch threads (and CPU request) of each train/teacher job."""
    only: tuple[str, ...] = ()
    """Row names or axis names to restrict the run to (empty: every row)."""
    seeds: tuple[int, ...] = ()
    """Training seeds in place of the grid's (empty: the grid's seeds for the profile)."""
    device: str = "cpu"
    """torch device of teacher, cache and training jobs (cpu, cuda or auto, resolved where the
    job runs); like threads, it is a parameter, not an input, so it changes no key."""
    gpus_per_train: float = 0.0
    """GPUs each teacher, cache and training job requests from Ray."""
    wandb: WandbSettings | None = None
    """Also log the training and evaluation jobs to W&B (`--track`); a parameter, not an input."""
    reuse_other_hosts: bool = False
    """Use finished teacher, cache and training jobs of another host class (or of no recorded
    class) where this host's own are missing, instead of retraining them here."""


def build_graph(s: PlanSettings, backend: Backend) -> JobGraph:
    """Expands the grid's rows into jobs keyed by their resolved inputs."""
    grid = s.grid
    graph = JobGraph(suite=s.suite, profile=s.profile)
    suite_hash = backend.suite_hash(s.suite)
    rows = grid.selected_rows(s.profile, s.only)
    if any(r.trained for r in rows):  # (torch is loaded for the class: only when it matters)
        graph.host, graph.eval_host = backend.host_class(s.threads), backend.host_class(1)
    collect = (
        graph.add(_collect_job(s, suite_hash, backend)) if any(r.trained for r in rows) else None
    )
    caches: dict[str, Job] = {}
    corpus = (
        graph.add(_corpus_job(s, suite_hash, backend))
        if any(r.teacher in BROAD_TEACHERS for r in rows) else None
    )  # fmt: skip
    for row in rows:
        if not row.trained:
            ev = graph.add(_eval_job(s, graph, row, None, None, suite_hash, backend))
            graph.evals.append((row, None, ev.key))
            continue
        assert collect is not None
        if row.teacher != "none" and row.teacher not in caches:
            caches[row.teacher] = _teacher_jobs(s, graph, collect, row.teacher, backend, corpus)
        for seed in s.seeds or grid.seeds_for(s.profile):
            job = _train_job(s, graph, row, seed, collect, caches.get(row.teacher), backend)
            train = graph.add(settle_host(s, graph, job, backend))
            ev = graph.add(_eval_job(s, graph, row, seed, train, suite_hash, backend))
            graph.evals.append((row, seed, ev.key))
    return graph


def _collect_job(s: PlanSettings, suite_hash: str, backend: Backend) -> Job:
    episodes = s.grid.episodes_per_task(s.profile)
    inputs = {"suite": suite_hash, "episodes_per_task": episodes,
              "code": backend.code_version("collect")}  # fmt: skip
    key = job_key("collect", inputs)
    out = s.layout.work / "data" / f"{s.suite.stem}_{episodes}ep-{key}"
    return Job(
        key=key, kind="collect", slot="collect", label=f"collect {episodes} demos/task",
        inputs=inputs, deps=(), output=str(out), ledger_dir=str(s.layout.work_ledger.dir),
        params={"suite": str(s.suite.resolve()), "episodes_per_task": episodes,
                "out_dir": str(out), "workers": s.grid.demo_workers},
        cpus=s.grid.demo_workers,
    )  # fmt: skip


def _corpus_job(s: PlanSettings, suite_hash: str, backend: Backend) -> Job:
    """The pretraining corpus of the run's profile, kept clear of the grid's suite. Its key
    hashes the recipe (counts, sources and every sampled range), the suite and the code."""
    from bench.data.corpus_recipe import recipe_for

    try:
        recipe = recipe_for(s.profile)
    except UserError as err:
        raise ConfigError(str(s.grid.path), "profile", str(err)) from None
    inputs = {"recipe": recipe.to_dict(), "recipe_hash": recipe.hash(), "suite": suite_hash,
              "code": backend.code_version("corpus")}  # fmt: skip
    key = job_key("corpus", inputs)
    out = s.layout.work / "corpus" / f"{s.suite.stem}_{s.profile}-{key}"
    return Job(
        key=key, kind="corpus", slot="corpus", label=f"corpus {s.profile}", inputs=inputs,
        deps=(), output=str(out), ledger_dir=str(s.layout.work_ledger.dir),
        params={"suite": str(s.suite.resolve()), "profile": s.profile, "out_dir": str(out)},
    )  # fmt: skip


def _teacher_jobs(
    s: PlanSettings, graph: JobGraph, collect: Job, teacher: str, backend: Backend,
    corpus: Job | None = None,
) -> Job:  # fmt: skip
    """The cache job of a teacher, after the job that trains it when it is an offline one (on
    the demonstrations, or on the corpus for a broad teacher)."""
    deps, trained_by = (collect.key,), None
    data_dir = collect.output
    ledger = str(s.layout.work_ledger.dir)
    common = {"teacher": teacher, "data_dir": data_dir, "profile": s.profile,
              "threads": s.threads, "device": s.device}  # fmt: skip
    if teacher in BROAD_TEACHERS:
        assert corpus is not None
        inputs = {"corpus": corpus.key, "teacher": teacher, "profile": s.profile,
                  "code": backend.code_version("teacher")}  # fmt: skip
        key = job_key("teacher", inputs)
        graph.add(Job(
            key=key, kind="teacher", slot=f"teacher/{teacher}", label=f"teacher {teacher}",
            inputs=inputs, params={**common, "data_dir": corpus.output}, deps=(corpus.key,),
            output=corpus.output, ledger_dir=ledger, cpus=s.threads, gpus=s.gpus_per_train,
        ))  # fmt: skip
        deps, trained_by = (collect.key, key), key
        common["corpus"] = corpus.output
    elif teacher in MINI_TEACHERS:
        inputs = {"data": collect.key, "teacher": teacher, "profile": s.profile,
                  "code": backend.code_version("teacher"), "host": graph.host["id"]}  # fmt: skip
        key, base = host_keys("teacher", inputs)
        job = graph.add(settle_host(s, graph, Job(
            key=key, kind="teacher", slot=f"teacher/{teacher}", label=f"teacher {teacher}",
            inputs=inputs, params={**common, **host_params(graph)}, deps=deps,
            output=data_dir, ledger_dir=ledger, cpus=s.threads, gpus=s.gpus_per_train,
            base_key=base,
        ), backend))  # fmt: skip
        deps, trained_by = (job.key,), job.key
    base_teacher = graph.jobs[trained_by].base_key if trained_by else None
    inputs = {"data": collect.key, "teacher": teacher, "teacher_job": trained_by,
              "profile": s.profile, "code": backend.code_version("cache"),
              "host": graph.host["id"]}  # fmt: skip
    key, base = host_keys("cache", inputs, {"teacher_job": base_teacher})
    return graph.add(settle_host(s, graph, Job(
        key=key, kind="cache", slot=f"cache/{teacher}", label=f"cache {teacher}",
        inputs=inputs, params={**common, **host_params(graph)}, deps=deps, output=data_dir,
        ledger_dir=ledger, cpus=s.threads, gpus=s.gpus_per_train, base_key=base,
    ), backend))  # fmt: skip


def _train_job(
    s: PlanSettings, graph: JobGraph, row: Row, seed: int, collect: Job, cache: Job | None,
    backend: Backend,
) -> Job:  # fmt: skip
    switches = {**row.config, **s.grid.train_overrides(s.profile), "seed": seed}
    try:
        resolved, cfg_hash = backend.resolve_train(s.profile, switches)
    except ConfigError as err:
        raise ConfigError(str(s.grid.path), row.source, f"{err.field}: {err.expected}") from None
    except UserError as err:
        raise ConfigError(str(s.grid.path), row.source, str(err)) from None
    inputs = {
        "data": collect.key, "cache": cache.key if cache else None, "profile": s.profile,
        "config": resolved, "config_hash": cfg_hash, "code": backend.code_version("train"),
        "host": graph.host["id"],
    }  # fmt: skip
    key, base = host_keys("train", inputs, {"cache": cache.base_key if cache else None})
    out = s.layout.work / "train" / f"{row.name}_s{seed}-{key}"
    deps = (collect.key,) + ((cache.key,) if cache else ())
    return Job(
        key=key, kind="train", slot=f"train/{row.name}/s{seed}", label=f"train {row.name} s{seed}",
        inputs=inputs, deps=deps, output=str(out), ledger_dir=str(s.layout.work_ledger.dir),
        params={"profile": s.profile, "switches": switches, "data_dir": collect.output,
                "out_dir": str(out), "config_hash": cfg_hash, "threads": s.threads,
                "device": s.device, **host_params(graph),
                "tracking": tracking(s, row, seed, "train", resolved).to_dict()},
        cpus=s.threads, gpus=s.gpus_per_train, base_key=base,
    )  # fmt: skip


def _eval_job(
    s: PlanSettings, graph: JobGraph, row: Row, seed: int | None, train: Job | None,
    suite_hash: str, backend: Backend,
) -> Job:  # fmt: skip
    ev = s.grid.eval
    categories = list(ev.categories) if ev.categories else None
    inputs = {
        "policy": train.key if train else row.policy, "suite": suite_hash, "name": row.name,
        "axis": row.axis, "seed": seed, "categories": categories, "clean_arm": ev.clean_arm,
        "replan": ev.replan, "code": backend.code_version("eval"),
    }  # fmt: skip
    # A trained policy's actions follow the kernels too (docs/orchestration.md, "Hosts"); the
    # scripted and random policies run no torch, and their keys hold no host.
    hosted = host_params(graph, graph.eval_host) if train else {}
    if train:
        inputs["host"] = graph.eval_host.get("id")
    key = job_key("eval", inputs)
    suffix = "" if seed is None else f" s{seed}"
    config = {
        "axis": row.axis, "row": row.name, "seed": seed, "profile": s.profile,
        "overrides": row.overrides, "report_row": row.report_row, "teacher": row.teacher,
        "grid": s.grid.path.name,
        "train_config_hash": train.params["config_hash"] if train else None, "job": key,
    }  # fmt: skip
    return Job(
        key=key, kind="eval", slot=f"eval/{row.name}" + ("" if seed is None else f"/s{seed}"),
        label=f"eval {row.name}{suffix}", inputs=inputs, deps=(train.key,) if train else (),
        output=str(s.layout.results), ledger_dir=str(s.layout.results_ledger.dir),
        params={"suite": str(s.suite.resolve()), "policy": train.output if train else row.policy,
                "results_dir": str(s.layout.results), "name": row.name, "config": config,
                "categories": categories, "workers": ev.workers, "clean_arm": ev.clean_arm,
                "replan": ev.replan, "train_ledger": train.ledger_dir if train else None,
                "train_key": train.key if train else None, **hosted,
                "tracking": tracking(s, row, seed, "eval",
                                     train.inputs["config"] if train else None).to_dict()},
        cpus=ev.workers,
    )  # fmt: skip


def host_params(graph: JobGraph, cls: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a host-bound job carries of its class (the training class unless `cls`): the id its
    runner checks it runs on, and the class its ledger record keeps."""
    cls = graph.host if cls is None else cls
    return {"host": cls.get("id"), "host_class": cls}


def host_keys(
    kind: str, inputs: dict[str, Any], bases: dict[str, str | None] | None = None
) -> tuple[str, str]:
    """(key, base key) of a host-bound job: the base key hashes the inputs without `host`, with
    the dependencies named in `bases` by their own base keys, so it is the same on every host
    (and the key such a job had before host classes entered keys)."""
    free = {k: v for k, v in inputs.items() if k != "host"}
    for name, base in (bases or {}).items():
        if free.get(name) is not None and base:
            free[name] = base
    return job_key(kind, inputs), job_key(kind, free)


def settle_host(s: PlanSettings, graph: JobGraph, job: Job, backend: Backend) -> Job:
    """The job to plan for a host-bound job: itself, unless its output is missing here and a
    finished job of the same work from another host class (or of no recorded class) exists;
    that one is noted in `graph.crossings` and used in its place with `reuse_other_hosts`."""
    if backend.probe(job).state != "missing":
        return job  # done or part-way on this host class: its own output
    for record in _same_work(job):
        found = replace(
            job, key=record["key"], inputs=record.get("inputs", {}), output=record["output"],
            params={**job.params, **({"out_dir": record["output"]} if "out_dir" in job.params
                                     else {})},
        )  # fmt: skip
        if backend.probe(found).state == "done":
            words = _recorded_host(record)
            graph.crossings.append(Crossing(job, found, words, s.reuse_other_hosts))
            return found if s.reuse_other_hosts else job
    return job


def _same_work(job: Job) -> list[dict[str, Any]]:
    """Ledger records of other keys with the job's base key, the most recent first."""
    ledger = Ledger(job.ledger_dir)
    found = []
    for path in sorted(ledger.dir.glob("*.json")) if ledger.dir.is_dir() else []:
        record = ledger.get(path.stem)
        if (record and record.get("kind") == job.kind and record.get("key") != job.key
                and record.get("base_key", record.get("key")) == job.base_key
                and record.get("output")):  # fmt: skip
            found.append(record)
    return sorted(found, key=lambda r: -float(r.get("finished_at") or 0))


def _recorded_host(record: dict[str, Any]) -> str:
    """The host class a ledger record's job ran on, in words."""
    from bench.core.host import UNKNOWN, host_label

    host_id = record.get("inputs", {}).get("host")
    cls = record.get("host") or record.get("result", {}).get("host")
    if isinstance(cls, dict):
        return f"{host_label(cls)} [{host_id or cls.get('id')}]"
    return f"[{host_id}]" if host_id else UNKNOWN


def tracking(
    s: PlanSettings, row: Row, seed: int | None, kind: str, resolved: dict[str, Any] | None
) -> TrackingOptions:
    """Where a grid job logs: the session `WORK/tensorboard/<grid>-<profile>/<row>/s<seed>`
    (one per row and seed; `<row>` alone for an untrained reference), W&B group the grid.
    `<grid>` is the grid file's name, or its folder's for a file named `grid.yaml`."""
    path = s.grid.path
    experiment = f"{path.parent.name if path.stem == 'grid' else path.stem}-{s.profile}"
    session = s.layout.work / "tensorboard" / experiment / row.name
    hparams: dict[str, Any] = {"row": row.name, "axis": row.axis}
    if seed is not None:
        session, hparams["seed"] = session / f"s{seed}", seed
    if resolved is None:
        hparams["policy"] = row.policy
    else:  # every switch from the resolved config, so each trained row shows every one
        flat = {**resolved.get("model", {}), **{k: v for k, v in resolved.items() if k != "model"}}
        hparams |= {name: flat[name] for name in SWITCHES if name in flat}
    wandb = s.wandb
    if wandb is not None and wandb.group is None:
        wandb = WandbSettings(wandb.project, wandb.entity, experiment)
    name = " ".join([row.name, *([] if seed is None else [f"s{seed}"]), kind])
    steps = int(resolved.get("steps", 0)) if resolved else 0
    return TrackingOptions(str(session), kind, name, hparams, wandb, steps)


# ---------------------------------------------------------------------------------------------
# Assessing the plan: what is cached, what will run and why.


@dataclass(frozen=True)
class Assessment:
    """The plan's verdict on one job."""

    action: str
    """`cached` (output exists), `resume` (partial output), `run`, or `unneeded` (missing, but
    every job that depends on it is cached)."""
    reason: str
    """Why, in words: `output exists: ...`, `no output`, `inputs changed: ...`."""


def assess(graph: JobGraph, backend: Backend) -> dict[str, Assessment]:
    """Probes every job's output; jobs whose dependents are all cached are not needed."""
    probes = {k: backend.probe(j) for k, j in graph.jobs.items()}
    dependents = graph.dependents()
    needed: dict[str, bool] = {}
    for key in reversed(list(graph.jobs)):  # dependents come after their dependencies
        job = graph.jobs[key]
        missing = probes[key].state != "done"
        needed[key] = missing and (job.kind == "eval" or any(needed[d] for d in dependents[key]))
    return {k: _verdict(graph.jobs[k], probes[k], needed[k]) for k in graph.jobs}


def _verdict(job: Job, probe: Probe, needed: bool) -> Assessment:
    if probe.state == "done":
        return Assessment("cached", f"output exists: {probe.detail}")
    if not needed:
        return Assessment("unneeded", "not needed: every job depending on it is cached")
    if probe.state == "partial":
        return Assessment("resume", f"partial output: {probe.detail}")
    previous = Ledger(job.ledger_dir).previous(job.slot, job.key)
    if previous is not None:
        return Assessment(
            "run", f"inputs changed: {changed_inputs(previous['inputs'], job.inputs)}"
        )
    return Assessment("run", "no output")
