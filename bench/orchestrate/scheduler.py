"""`perturbation-suite run`: expand an ablation grid into jobs and run what is not done yet.

The plan is the job graph of bench.orchestrate.jobs with a verdict per job (cached, resume, run,
not needed).
The scheduler starts every job whose dependencies are finished, as executor slots free up; a
failed job marks the jobs that depend on it as skipped, and everything else still runs. Finished
jobs are recorded in their ledgers as they finish, so an interrupted run (Ctrl-C, kill -9, a lost
machine) continues where it stopped when the same command is run again.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from bench.core.errors import ConfigError, UserError
from bench.core.files import atomic_write_text
from bench.core.paths import REPO
from bench.orchestrate.executors import LocalExecutor, RayExecutor
from bench.orchestrate.grid import Grid, load_grid
from bench.orchestrate.jobs import (
    HOST_BOUND,
    KINDS,
    Assessment,
    Backend,
    Job,
    JobGraph,
    Layout,
    Ledger,
    PlanSettings,
    assess,
    build_graph,
)
from bench.orchestrate.view import POLL_S, STATE_ORDER, JobView, duration, format_bar
from bench.tracking.base import WandbSettings

EXECUTORS = ("local", "ray")
MANIFEST = "grid.json"  # <results>/grid.json: the rows of the last run and their store runs


@dataclass
class RunArgs:
    """Arguments of one grid run (the flags of `perturbation-suite run`)."""

    grid: Path
    """The ablation grid file, e.g. suites/ablations/arps.yaml."""
    profile: str | None = None
    """Scale profile (quick | mini | paper); None: the grid's `profile`."""
    suite: Path | None = None
    """Suite to collect demos on and evaluate against; None: the grid's `suite`."""
    executor: str = "local"
    """`local` (a pool of worker processes) or `ray`."""
    jobs: int = 2
    """Jobs run at once by the local executor; each train job then uses cores/jobs threads."""
    ray_address: str | None = None
    """Ray cluster to submit to (e.g. `auto`, `ray://host:10001`); None starts a local instance."""
    ray_cpus: int = 2
    """CPUs of the local Ray instance started when no address is given."""
    dry_run: bool = False
    """Print the plan (what will run, what is cached and why) and run nothing."""
    results: Path = Path("results")
    """Results directory: the store that evaluations write, and their job ledger."""
    work: Path = Path("runs")
    """Artefact directory: demonstrations, teachers, checkpoints, job ledgers and logs."""
    only: tuple[str, ...] = ()
    """Restrict the run to these row or axis names (and the jobs they need)."""
    seeds: tuple[int, ...] = ()
    """Training seeds of every trained row in place of the grid's `seeds` (empty: the grid's),
    e.g. a replication on a disjoint seed set."""
    device: str = "cpu"
    """torch device of the teacher, cache and training jobs: cpu, cuda or auto."""
    gpus_per_train: float = 0.0
    """GPUs each teacher, cache and training job requests from Ray (a fraction shares one)."""
    wandb: WandbSettings | None = None
    """`--track`: the training and evaluation jobs also log to W&B (TensorBoard always)."""
    reuse_other_hosts: bool = False
    """Use finished teacher, cache and training jobs of another host class where this class has
    none, instead of training them again here (`--reuse-other-hosts`)."""


@dataclass
class RunSummary:
    """What a grid run planned and what became of each job."""

    graph: JobGraph
    verdicts: dict[str, Assessment]
    """The plan's verdict per job key."""
    states: dict[str, str] = field(default_factory=dict)
    """Final state per job key: cached, done, failed, skipped, unneeded (or planned, dry run)."""
    failures: dict[str, str] = field(default_factory=dict)
    """Job key -> why it failed or was skipped."""
    manifest: Path | None = None
    """`<results>/grid.json` when written."""

    @property
    def executed(self) -> list[str]:
        """Keys of the jobs that ran to completion in this run."""
        return [k for k, s in self.states.items() if s == "done"]

    @property
    def exit_code(self) -> int:
        return 1 if self.failures else 0


def _seeds(seeds: tuple[int, ...]) -> tuple[int, ...]:
    """`--seeds`, checked: distinct integers >= 0."""
    seeds = tuple(seeds)
    if any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in seeds):
        raise UserError(f"--seeds {','.join(map(str, seeds))}: expected integers >= 0")
    if len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {','.join(map(str, seeds))}: expected distinct seeds")
    return seeds


def run(args: RunArgs, backend: Backend | None = None, out: TextIO | None = None) -> RunSummary:
    """Plans the grid, prints the plan, and unless `dry_run` runs every job not yet done."""
    out = out or sys.stdout
    if args.executor not in EXECUTORS:
        raise UserError(f"--executor {args.executor}: expected one of {', '.join(EXECUTORS)}")
    if args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: expected at least 1")
    check_devices(args)
    if backend is None:
        from bench.orchestrate.runners import HarnessBackend

        backend = HarnessBackend()
    grid = load_grid(args.grid)
    settings = PlanSettings(
        grid=grid, profile=args.profile or grid.profile, suite=_suite_path(args, grid),
        layout=Layout(args.work, args.results), threads=threads_per_job(args.jobs),
        only=tuple(args.only), seeds=_seeds(args.seeds), device=args.device,
        gpus_per_train=args.gpus_per_train, wandb=args.wandb,
        reuse_other_hosts=args.reuse_other_hosts,
    )  # fmt: skip
    if args.dry_run:
        graph = build_graph(settings, backend)
        verdicts = assess(graph, backend)
        print_plan(settings, graph, verdicts, out, detailed=True)
        return RunSummary(graph, verdicts, states={k: v.action for k, v in verdicts.items()})
    settings.layout.work.mkdir(parents=True, exist_ok=True)
    with _exclusive(settings.layout.work), _sigterm_as_interrupt():
        # Planned under the lock: no other run changes the outputs between plan and execution.
        graph = build_graph(settings, backend)
        verdicts = assess(graph, backend)
        print_plan(settings, graph, verdicts, out, detailed=False)
        summary = RunSummary(graph, verdicts)
        executor = _make_executor(args, backend, settings)
        view = JobView(graph, out)
        try:
            Scheduler(graph, verdicts, executor, settings.layout, view, summary).run()
        except KeyboardInterrupt:
            view.close()
            out.write(f"interrupted after {len(summary.executed)} finished jobs; run the same "
                      "command again to continue\n")  # fmt: skip
            raise
        finally:
            executor.close()
            view.close()
            summary.manifest = write_manifest(settings, graph, summary)
    print_summary(settings, summary, out)
    return summary


def check_devices(args: RunArgs) -> None:
    """Refuses `--device` / `--gpus-per-train` combinations that could only fail in the jobs."""
    from bench.core.devices import DEVICE_CHOICES, resolve_device

    gpus = args.gpus_per_train
    if args.device not in DEVICE_CHOICES:
        raise UserError(f"--device {args.device}: expected one of {', '.join(DEVICE_CHOICES)}")
    if not gpus >= 0 or (gpus > 1 and not float(gpus).is_integer()):
        raise UserError(
            f"--gpus-per-train {gpus:g}: expected a fraction in [0, 1] or a whole number of GPUs"
        )
    if args.executor == "local" and gpus:
        raise UserError(
            f"--gpus-per-train {gpus:g}: a Ray resource request (--executor ray); the local "
            "executor runs the jobs on this machine, where --device cuda uses its GPU"
        )
    if args.executor == "local":
        resolve_device(args.device)  # the jobs run here: `cuda` without a GPU fails at once


def threads_per_job(parallel: int) -> int:
    """Torch/OpenMP threads per job so that parallel jobs do not oversubscribe the cores."""
    return max(1, available_cores() // max(1, parallel))


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _suite_path(args: RunArgs, grid: Grid) -> Path:
    if args.suite is not None:
        if not Path(args.suite).is_file():
            raise UserError(f"--suite {args.suite}: no such file")
        return Path(args.suite)
    if grid.suite is None:
        raise ConfigError(str(grid.path), "suite", "a suite file (or pass --suite)")
    if grid.suite.is_absolute() or grid.suite.is_file():
        found = grid.suite if grid.suite.is_file() else None
    else:  # relative to the current directory, else to the grid's directory or one above it
        bases = [grid.path.resolve().parent, *grid.path.resolve().parents]
        found = next((b / grid.suite for b in bases if (b / grid.suite).is_file()), None)
    if found is None:
        raise ConfigError(
            str(grid.path), "suite", f"an existing suite file ({grid.suite} not found)"
        )
    return found


def _make_executor(args: RunArgs, backend: Backend, settings: PlanSettings) -> Any:
    if args.executor == "ray":
        return RayExecutor(backend, settings.threads, settings.layout.work,
                           address=args.ray_address, num_cpus=args.ray_cpus,
                           gpus=args.gpus_per_train)  # fmt: skip
    return LocalExecutor(backend, args.jobs, settings.threads)


@contextlib.contextmanager
def _exclusive(work: Path) -> Iterator[None]:
    """Holds `<work>/.run.lock` so that two runs never write the same artefacts at once; the
    lock is the kernel's and disappears with the process, even after kill -9."""
    import fcntl

    path = work / ".run.lock"
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise UserError(
                f"{work} is in use by a running `perturbation-suite run` ({holder}); wait for it "
                "or pass another --work directory"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        yield


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM stops the jobs as Ctrl-C does, instead of leaving them to their watchdogs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# ---------------------------------------------------------------------------------------------
# Scheduling.


# Which ready job takes a free slot first. Upstream kinds first (a teacher unblocks many
# trainings); then evaluations, so a finished checkpoint's episodes reach the store before more
# training starts; among trainings, those a stopped run left part-way come before fresh ones
# (their checkpoint is the nearest to an evaluation, and rows added to a grid do not hold back
# what is half done); then seed by seed, so a grid stopped part-way leaves whole seed sets
# (every row's seed 0) rather than every seed of the first rows. Ties keep the plan order.
LAUNCH_ORDER = ("collect", "corpus", "teacher", "cache", "eval", "train")
assert sorted(LAUNCH_ORDER) == sorted(KINDS), "LAUNCH_ORDER ranks every job kind once"


def launch_rank(job: Job, resuming: bool = False) -> tuple[int, int, int]:
    """Sort key of a job among the ready ones: its kind's place in LAUNCH_ORDER, then for a
    training whether it resumes partial output (first) and its seed."""
    if job.kind != "train":
        return LAUNCH_ORDER.index(job.kind), 0, 0
    seed = int(job.params.get("switches", {}).get("seed", 0))
    return LAUNCH_ORDER.index(job.kind), 0 if resuming else 1, seed


class Scheduler:
    """Starts ready jobs as slots free up and records each as it finishes."""

    def __init__(
        self, graph: JobGraph, verdicts: dict[str, Assessment], executor: Any, layout: Layout,
        view: JobView, summary: RunSummary,
    ) -> None:  # fmt: skip
        self.graph, self.executor, self.layout, self.view = graph, executor, layout, view
        self.summary = summary
        self.states = summary.states
        for key, verdict in verdicts.items():
            self.states[key] = {"cached": "cached", "unneeded": "unneeded"}.get(
                verdict.action, "queued"
            )
        self.started: dict[str, float] = {}
        resuming = {key for key, verdict in verdicts.items() if verdict.action == "resume"}
        self.ready_order = sorted(
            graph.jobs.items(), key=lambda kv: launch_rank(kv[1], kv[0] in resuming)
        )

    def run(self) -> None:
        self.view.start(self.states)
        try:
            while True:
                self._launch_ready()
                if not self.started:
                    for key in [k for k, s in self.states.items() if s == "queued"]:
                        self._finish(key, "skipped", "a dependency is not available")
                    break
                for kind, key, payload in self.executor.poll(POLL_S):
                    self._handle(kind, key, payload)
                self.view.tick()
        except KeyboardInterrupt:
            self.executor.cancel()
            for key in self.started:
                self.states[key] = "interrupted"
            raise

    def _launch_ready(self) -> None:
        for key, job in self.ready_order:
            if self.states[key] != "queued":
                continue
            deps = [self.states[d] for d in job.deps]
            bad = [d for d in job.deps if self.states[d] in ("failed", "skipped")]
            if bad:
                why = f"dependency failed: {self.graph.jobs[bad[0]].label}"
                self._finish(key, "skipped", why)
            elif all(s in ("cached", "done") for s in deps) and self.executor.free_slots() > 0:
                self.executor.submit(job, self.layout.log_path(job))
                self.started[key] = time.time()
                self.states[key] = "running"
                self.view.changed(key, "running", f"log: {self.layout.log_path(job)}")

    def _handle(self, kind: str, key: str, payload: Any) -> None:
        if kind == "progress":
            self.view.progress(key, payload)
            return
        started = self.started.pop(key, time.time())
        if kind == "done":
            job = self.graph.jobs[key]
            log_here = isinstance(payload, dict) and payload.pop("log_on_driver", False)
            try:
                Ledger(job.ledger_dir).record(job, payload, started, time.time())
            except OSError as err:
                self._finish(key, "failed", f"could not write its ledger record: {err}")
                return
            if log_here:
                from bench.orchestrate.runners import log_evaluation_job

                log_evaluation_job(job.params, payload["run_id"])  # the store is on this host
            self._finish(key, "done", duration(time.time() - started))
        else:
            log = self.layout.log_path(self.graph.jobs[key])
            self._finish(key, "failed", f"{payload} (log: {log})")

    def _finish(self, key: str, state: str, detail: str) -> None:
        self.states[key] = state
        if state in ("failed", "skipped"):
            self.summary.failures[key] = detail
        self.view.changed(key, state, detail)


# ---------------------------------------------------------------------------------------------
# Reporting.


def print_plan(
    s: PlanSettings, graph: JobGraph, verdicts: dict[str, Assessment], out: TextIO,
    detailed: bool,
) -> None:  # fmt: skip
    counts: dict[str, int] = {}
    for v in verdicts.values():
        counts[v.action] = counts.get(v.action, 0) + 1
    words = {"run": "to run", "resume": "to resume", "cached": "cached", "unneeded": "not needed"}
    tally = ", ".join(f"{counts[a]} {w}" for a, w in words.items() if counts.get(a))
    out.write(f"grid {s.grid.path} | profile {s.profile} | suite {s.suite} | "
              f"{len(graph.jobs)} jobs: {tally}\n")  # fmt: skip
    print_hosts(graph, out)
    if detailed:
        action_w = {"run": "will run", "resume": "will resume", "cached": "cached",
                    "unneeded": "skip"}  # fmt: skip
        label_w = max((len(j.label) for j in graph.jobs.values()), default=10)
        for key, job in graph.jobs.items():
            v = verdicts[key]
            out.write(f"  {action_w[v.action]:<11} {job.label:<{label_w}}  {key}  {v.reason}\n")
    out.flush()


def print_hosts(graph: JobGraph, out: TextIO) -> None:
    """The host class of this run's trainings, and every finished job of another class the plan
    found for them: retrained here, or reused with --reuse-other-hosts. Said before anything
    runs, so that no table mixes host classes without a word."""
    from bench.core.host import host_label

    if not any(j.kind in HOST_BOUND for j in graph.jobs.values()) and not graph.crossings:
        return
    out.write(f"host class of the teacher, cache and training jobs: {host_label(graph.host)} "
              f"[{graph.host.get('id')}]\n")  # fmt: skip
    for c in graph.crossings:
        where = portable(c.found.output)
        if c.reused:
            out.write(f"  reusing {c.job.label} made on another host class ({c.host}): "
                      f"{where} (--reuse-other-hosts)\n")  # fmt: skip
        else:
            out.write(f"  {c.job.label}: the same job made on another host class ({c.host}) is "
                      f"in {where}; running it again on this host class (--reuse-other-hosts "
                      "would reuse it)\n")  # fmt: skip


def print_summary(s: PlanSettings, summary: RunSummary, out: TextIO) -> None:
    counts: dict[str, int] = {}
    for state in summary.states.values():
        counts[state] = counts.get(state, 0) + 1
    out.write("finished: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) + "\n")
    for key, why in summary.failures.items():
        out.write(f"  {summary.states[key]:<8} {summary.graph.jobs[key].label}: {why}\n")
    out.write(f"results: {s.layout.results} (store.sqlite; rows of this run in {MANIFEST})\n")
    out.write(f"next: perturbation-suite table --results {s.layout.results}\n")
    out.flush()


def write_manifest(s: PlanSettings, graph: JobGraph, summary: RunSummary) -> Path:
    """`<results>/grid.json`: each evaluated row and seed of the grid, its eval job, state and
    store run. Rows outside this run (`--only`) keep their entries from earlier runs of the same
    grid, profile and suite, where the grid and suite are the same files of a checkout: run from
    another clone or worktree, `/a/suites/g.yaml` and `/b/suites/g.yaml` are the same grid."""
    ident = {"grid": str(s.grid.path.resolve()), "profile": s.profile,
             "suite": str(s.suite.resolve())}  # fmt: skip
    entries: dict[tuple[str, Any], dict[str, Any]] = {}
    with contextlib.suppress(UserError, ValueError, KeyError, TypeError):
        old = load_manifest(s.layout.results)
        if _same_grid(old, ident):
            entries = {(r["name"], r["seed"]): r for r in old["rows"]}
    for row, seed, key in graph.evals:
        entries[(row.name, seed)] = {
            "name": row.name, "axis": row.axis, "seed": seed, "report_row": row.report_row,
            "policy": row.policy or "trained", "overrides": row.overrides, "job": key,
            "state": summary.states.get(key), "run_id": _run_of(graph.jobs[key]),
        }  # fmt: skip
    order = {r.name: i for i, r in enumerate(s.grid.rows())}
    rows = sorted(entries.values(), key=lambda r: (order.get(r["name"], len(order)),
                                                  r["seed"] is None, r["seed"] or 0))  # fmt: skip
    data = {**ident, "written_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "rows": rows}
    path = s.layout.results / MANIFEST
    atomic_write_text(path, json.dumps(data, indent=1))
    return path


def portable(path: str | None) -> str | None:
    """A path of the machine that ran the grid, as the same command would name it in a fresh
    checkout: from its `suites/` or `runs/` folder on (`/tmp/x/suites/a.yaml` -> `suites/a.yaml`),
    else relative to the checkout, else its file name."""
    if not path:
        return path
    parts = Path(path).parts
    for anchor in ("suites", "runs"):
        if anchor in parts:
            index = len(parts) - 1 - parts[::-1].index(anchor)
            return str(Path(*parts[index:]))
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return Path(path).name


def _same_grid(old: dict[str, Any], ident: dict[str, str]) -> bool:
    """Whether a manifest on disk names the grid, profile and suite of `ident` (paths compared
    as a fresh checkout would name them)."""
    return old.get("profile") == ident["profile"] and all(
        portable(old.get(k)) == portable(ident[k]) for k in ("grid", "suite")
    )


def _run_of(job: Job) -> str | None:
    """The store run of an eval job: from its ledger record, else looked up by the job key that
    every evaluation stores in its config."""
    record = Ledger(job.ledger_dir).get(job.key)
    if record:
        return record.get("result", {}).get("run_id")
    from bench.store import DB_NAME, Store

    if not (Path(job.output) / DB_NAME).is_file():
        return None
    store = Store(job.output, create=False)
    try:
        found = store.query_df(
            "SELECT run_id FROM runs WHERE json_extract(config_json, '$.job') = ? "
            "ORDER BY updated_at DESC LIMIT 1", (job.key,),
        )  # fmt: skip
    finally:
        store.close()
    return str(found["run_id"].iloc[0]) if len(found) else None


def load_manifest(results: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of the last grid run into `results` (UserError when there is none)."""
    path = Path(results) / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"no {MANIFEST} in {results}: run `perturbation-suite run GRID`") from None


__all__ = ["STATE_ORDER", "Job", "JobView", "RunArgs", "RunSummary", "format_bar", "load_manifest",
           "portable", "run", "threads_per_job"]
