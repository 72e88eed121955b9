"""Evaluation of a policy over a suite, episode by episode into the results store.

Every policy sees exactly the episodes the suite fixes (variant seeds). For each perturbed variant
the clean twin (same task and seed, no perturbation) can run as a matched control arm. Workers are
persistent processes that load the policy and build the scenes once. Each finished episode is
written to the store at once, so an interrupted evaluation resumes with the episodes not yet
recorded; none is lost and none is duplicated. Records go through a `Recorder`
(bench/evaluation/recorder.py): the store itself by default, or a writer in another process (the
orchestrator's driver, when the evaluation runs on another node of a Ray cluster).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from bench.core.devices import resolve_device
from bench.core.errors import UserError, choices_hint
from bench.core.host import host_class
from bench.core.vocabulary import CATEGORIES, IN_DOMAIN, REPLAN, SCENE_CATEGORIES
from bench.evaluation.recorder import Recorder, StoreRecorder
from bench.policies.protocol import Policy
from bench.policies.specs import (
    checkpoint_training_seed,
    load_policy,
    policy_identity,
    prepare_policy,
    training_hosts,
)
from bench.sim.rollout import EpisodeOutcome, run_episode
from bench.store import EpisodeRecord
from bench.suite import Suite, Variant, load_suite

Job = tuple[Variant, str]  # (the variant as stored, arm)


def plan_episodes(
    suite: Suite,
    categories: Iterable[str] | None = None,
    tasks: Iterable[str] | None = None,
    clean_arm: bool = True,
) -> list[Job]:
    """The episodes of an evaluation in a stable order that rebuilds scenes rarely: per task, the
    in-domain episodes and the clean twins (all on the unperturbed scene), then the perturbed
    variants: first those that keep the clean scene, then the others grouped by category."""
    cats = list(categories) if categories else [IN_DOMAIN, *suite.categories]
    for c in cats:
        if c != IN_DOMAIN and c not in CATEGORIES:
            raise UserError(f"unknown category {c!r}{choices_hint(c, [IN_DOMAIN, *CATEGORIES])}")
        if c != IN_DOMAIN and c not in suite.categories:
            known = [IN_DOMAIN, *suite.categories]
            raise UserError(f"category {c!r} is not in suite {suite.path}{choices_hint(c, known)}")
    task_list = list(tasks) if tasks else list(suite.tasks)
    for t in task_list:
        if t not in suite.tasks:
            hint = choices_hint(t, suite.tasks)
            raise UserError(f"task {t!r} is not in suite {suite.path}{hint}")
    jobs: list[Job] = []
    for task in task_list:
        perturbed = [v for c in cats if c != IN_DOMAIN for v in suite.variants(task, c)]
        # Categories that keep the clean scene (robot, language, noise) first, then one scene each.
        perturbed.sort(key=lambda v: v.category in SCENE_CATEGORIES)
        if IN_DOMAIN in cats:
            jobs += [(v, "perturbed") for v in suite.in_domain(task)]
        if clean_arm:
            jobs += [(v, "clean") for v in perturbed]
        jobs += [(v, "perturbed") for v in perturbed]
    return jobs


_WORKER: dict[str, Any] = {}


def _init_worker(
    suite_path: str,
    policy_spec: str,
    threads: int = 1,
    render_threads: int | None = None,
    policy: Policy | None = None,
    device: str = "cpu",
) -> None:
    """Sets up one evaluation process: its scenes and its own policy, built from the spec (a
    checkpoint on `device`).

    Worker processes are spawned, so what reaches them is the spec string (in `initargs`), never
    a policy object: each builds its own, and a policy need not be picklable. `policy` is the one
    the parent already built, reused when the parent evaluates in-process.
    """
    if render_threads is not None:  # before the first scene creates the renderer
        os.environ.setdefault("LP_NUM_THREADS", str(render_threads))
    import torch

    from bench.sim.env import EnvPool

    torch.set_num_threads(threads)
    suite = load_suite(suite_path)
    # The scenes of the same suite file are kept for the next evaluation in this process (a warm
    # orchestrator worker): building them and compiling the shaders costs ~15 s on a CPU.
    key = (str(Path(suite_path).resolve()), suite.raw_hash)
    if _WORKER.get("pool_key") != key:
        if "pool" in _WORKER:
            _WORKER["pool"].close()
        _WORKER.update(pool=EnvPool(suite), pool_key=key)
    if policy is None:
        policy = load_policy(policy_spec, suite, device)
    _WORKER.update(suite=suite, policy=policy)


def release_scenes() -> None:
    """Closes the scenes this process keeps between evaluations."""
    if "pool" in _WORKER:
        _WORKER["pool"].close()
    _WORKER.clear()


def _run_job(variant_id: str, arm: str, replan: int) -> EpisodeOutcome:
    suite: Suite = _WORKER["suite"]
    variant = suite.variant(variant_id)
    played = variant.clean_twin() if arm == "clean" else variant
    env = _WORKER["pool"].get(variant.task)
    out = run_episode(env, _WORKER["policy"], played, replan=replan, arm=arm)
    # The control arm is stored under its perturbed variant's id, category and level.
    out.variant_id, out.category, out.level = variant.id, variant.category, variant.level
    return out


@dataclass(frozen=True)
class EvalResult:
    """What one `evaluate_run` did, for the line `eval` prints.

    Attributes:
        run_id: the run evaluated into.
        planned: the episodes the selection asks for.
        stored: those already in the store when it started (kept as they are).
        evaluated: those it ran now (the rest, and with `retry_errors` the stored errors).
        identity: the policy's identity in the run config (`policy_identity`).
    """

    run_id: str
    planned: int
    stored: int
    evaluated: int
    identity: str


def evaluate(*args: Any, **kwargs: Any) -> str:
    """`evaluate_run` (the same arguments), returning only the run id."""
    return evaluate_run(*args, **kwargs).run_id


def evaluate_run(
    suite_path: str | Path,
    policy_spec: str,
    results_dir: str | Path,
    name: str,
    config: dict[str, Any] | None = None,
    categories: list[str] | None = None,
    tasks: list[str] | None = None,
    workers: int = 1,
    clean_arm: bool = True,
    progress: bool = True,
    replan: int = REPLAN,
    device: str = "cpu",
    retry_errors: bool = False,
    connect_timeout: float | None = None,
    recorder: Recorder | None = None,
) -> EvalResult:
    """Evaluates `policy_spec` on a suite; returns what it did: the run id, how many episodes
    were stored already and how many it evaluated.

    The spec is `expert`, `random`, a checkpoint directory or `module.path:factory[?k=v&...]`
    (bench/policies/specs.py); it is checked before anything is written or drawn, so a bad spec
    fails with its message alone. `config` is stored with the run (the table groups rows by
    `config["axis"]`); the policy's identity (for an import spec: the spec and the object's
    `weights_hash`), the replan interval and the episode selection are added to it so that a
    different policy or protocol is a different run. `device` (cpu, cuda or auto) is where a
    checkpoint policy runs in every worker; it is not part of the run's identity. A rerun
    evaluates only the episodes not yet recorded; with `retry_errors`, also those recorded with
    an error (their records are replaced). `recorder` receives the run and its episodes (default:
    a StoreRecorder of `results_dir`). `connect_timeout` bounds how long the first connection
    to a policy server waits for it to accept (None: the client's default,
    bench/policies/remote.py).
    """
    from bench.sim.env import check_robots

    device = resolve_device(device)
    suite = load_suite(suite_path)
    jobs = plan_episodes(suite, categories, tasks, clean_arm)
    check_robots(suite, sorted({v.task for v, _ in jobs}))  # before a worker builds a scene
    built = prepare_policy(policy_spec, suite, connect_timeout=connect_timeout)
    recorder = recorder if recorder is not None else StoreRecorder(results_dir)
    seed = checkpoint_training_seed(policy_spec)
    identity = policy_identity(policy_spec, built)
    run_config = {
        **({"seed": seed} if seed is not None else {}),  # the table pools runs by it
        **(config or {}),
        "policy": identity,
        "replan": replan,
        "categories": sorted(categories) if categories else None,
        "tasks": sorted(tasks) if tasks else None,
        "clean_arm": clean_arm,
    }
    start = (name, run_config, policy_spec, str(suite.path), suite.raw_hash)
    # Where the policy was trained and where its episodes are rolled out (one thread a worker).
    hosts = {"train": training_hosts(policy_spec), "eval": host_class(threads=1)}
    run_id, done = recorder.start_run(*start, include_errors=True, hosts=hosts)
    stored = len({(v.id, arm) for v, arm in jobs} & done)
    if retry_errors:  # the stored errors are evaluated again
        run_id, done = recorder.start_run(*start, include_errors=False, hosts=hosts)
    todo = [(v, arm) for v, arm in jobs if (v.id, arm) not in done]
    try:
        _execute(
            recorder, run_id, suite, policy_spec, built, todo, workers, replan, progress,
            len(jobs), device,
        )  # fmt: skip
    except KeyboardInterrupt:
        recorder.finish(run_id, "interrupted")
        raise
    recorder.finish(run_id, "done")
    return EvalResult(run_id, len(jobs), stored, len(todo), identity)


def _execute(
    recorder: Recorder,
    run_id: str,
    suite: Suite,
    policy_spec: str,
    built: Policy | None,
    todo: list[Job],
    workers: int,
    replan: int,
    progress: bool,
    total: int,
    device: str = "cpu",
) -> None:
    from tqdm import tqdm

    if not todo:  # a finished run: no scene to build, no policy to load
        return
    serial = workers <= 1 or len(todo) <= 1
    if serial:  # the policy and the scenes load before the bar, which a failure never shows
        _init_worker(str(suite.path), policy_spec, policy=built, device=device)
    bar = tqdm(total=total, initial=total - len(todo), desc="eval", unit="ep", disable=not progress)
    tally = {"ok": 0, "n": 0, "err": 0, "t0": time.perf_counter()}

    def record(out: EpisodeOutcome) -> None:
        fields = {k: v for k, v in asdict(out).items() if k != "queries"}
        recorder.record(run_id, [EpisodeRecord(**fields)])
        tally["n"] += 1
        tally["ok"] += bool(out.success)
        tally["err"] += out.error is not None
        rate = tally["n"] / max(1e-9, time.perf_counter() - tally["t0"]) * 60
        bar.set_postfix(
            success=f"{tally['ok']}/{tally['n']}", errors=tally["err"], ep_per_min=f"{rate:.1f}"
        )
        bar.update(1)

    if serial:
        for v, arm in todo:
            record(_run_job(v.id, arm, replan))
    else:
        _execute_pool(suite, policy_spec, todo, workers, replan, record, device)
    bar.close()


def _execute_pool(
    suite: Suite,
    policy_spec: str,
    todo: list[Job],
    workers: int,
    replan: int,
    record: Any,
    device: str = "cpu",
) -> None:
    ctx = get_context("spawn")
    # Mesa lavapipe starts a rasteriser thread per core in every worker; share the cores instead.
    render_threads = max(1, (os.cpu_count() or 1) // workers)
    # The spec, not the object; each worker loads its own (a checkpoint on `device`).
    init_args = (str(suite.path), policy_spec, 1, render_threads, None, device)
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=init_args
    ) as pool:
        queue = list(todo)
        inflight = set()
        while queue or inflight:
            while queue and len(inflight) < 2 * workers:
                v, arm = queue.pop(0)
                inflight.add(pool.submit(_run_job, v.id, arm, replan))
            finished, inflight = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in finished:
                record(fut.result())
