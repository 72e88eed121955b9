"""Simulator and rollout benchmarks (figures printed by `perturbation-suite benchmark ...`).

- env: per task, the time to make the scene, reset, step physics and render both cameras.
- render: render on demand vs rendering every step (scripted expert replayed in chunks of 8).
- harness: an evaluation through the store vs a bare loop of the same steps, renders and calls.
- workers: episodes/hour of the evaluation with 1 and 2 worker processes.
- collect: demos/minute per task with 1 and 2 collection workers, and MB per 100 demos.
- eval-profile: where an evaluation's time goes (scene builds, resets, renders, policy queries,
  physics) on an evenly spaced sample of a suite's episodes, and the whole suite's projected time.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.core.vocabulary import REPLAN
from bench.data.collect import collect
from bench.data.splits import evenly_spaced
from bench.evaluation.evaluate import evaluate, plan_episodes
from bench.policies.expert import ExpertPolicy
from bench.policies.protocol import Observation
from bench.policies.specs import RandomPolicy, load_policy
from bench.sim.env import EnvPool, SuiteEnv
from bench.sim.rollout import run_episode
from bench.store import Store
from bench.suite import Variant, load_suite


def env_timings(suite_path: str, repeats: int = 20) -> list[dict[str, Any]]:
    """Milliseconds to make, reset, step and render, per task (medians over `repeats`)."""

    suite = load_suite(suite_path)
    rows = []
    for task in suite.tasks:
        t0 = time.perf_counter()
        env = SuiteEnv(suite, task)
        make = time.perf_counter() - t0
        v = suite.in_domain(task)[0]
        env.reset(v)
        env.render()  # the first render compiles shaders; not what a rollout pays per frame
        resets, steps, renders = [], [], []
        for _ in range(repeats):
            resets.append(_timed(env.reset, v))
            steps.append(_timed(env.step, np.zeros(4, np.float32)))
            renders.append(_timed(env.render))
        env.close()
        rows.append(
            {
                "task": task,
                "make_s": make,
                "reset_ms": 1e3 * statistics.median(resets),
                "step_ms": 1e3 * statistics.median(steps),
                "render_ms": 1e3 * statistics.median(renders),
            }
        )
    return rows


def _timed(fn: Any, *args: Any) -> float:
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


class ReplayPolicy:
    """Replays recorded expert actions in chunks: the scripted expert as a chunking pixel policy
    (the simulator is deterministic, so the replay succeeds like the expert did)."""

    name, needs_images = "expert-replay", True

    def __init__(self, plans: dict[int, np.ndarray], chunk: int = 8) -> None:
        self.plans, self.chunk, self.t, self.plan = plans, chunk, 0, np.zeros((1, 4))

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self.plan, self.t = self.plans[seed], 0

    def act(self, obs: Observation) -> np.ndarray:
        chunk = self.plan[self.t : self.t + self.chunk]
        self.t += len(chunk)
        return chunk if len(chunk) else np.zeros((1, 4), np.float32)


class _EveryFrame:
    every_frame = True

    def on_query(self, *args: Any) -> None:
        pass

    def on_step(self, *args: Any) -> None:
        pass


def render_on_demand(suite_path: str, task: str, episodes: int = 6, replan: int = REPLAN) -> dict:
    """Episodes/hour with cameras rendered only at queries vs at every step."""

    suite = load_suite(suite_path)
    env = SuiteEnv(suite, task)
    variants = suite.in_domain(task)[:episodes]
    plans = {v.seed: _expert_plan(env, v, ExpertPolicy()) for v in variants}
    env.reset(variants[0])
    env.render()
    out = {}
    for label, observer in (("on_demand", None), ("every_step", _EveryFrame())):
        t0, wins = time.perf_counter(), 0
        for v in variants:
            o = run_episode(env, ReplayPolicy(plans, replan), v, replan=replan, observer=observer)
            wins += bool(o.success)
        out[label] = {
            "episodes_per_hour": 3600 * len(variants) / (time.perf_counter() - t0),
            "successes": wins,
            "episodes": len(variants),
        }
    env.close()
    out["ratio"] = out["on_demand"]["episodes_per_hour"] / out["every_step"]["episodes_per_hour"]
    return out


def _expert_plan(env: Any, v: Variant, expert: Any) -> np.ndarray:

    actions: list[np.ndarray] = []

    class Keep(_EveryFrame):
        every_frame = False

        def on_step(self, step: int, obs: Any, action: np.ndarray, success: bool) -> None:
            actions.append(np.asarray(action, np.float32))

    run_episode(env, expert, v, replan=1, observer=Keep())
    return np.stack(actions)


def harness_overhead(
    suite_path: str,
    categories: tuple[str, ...] | None = None,
    replan: int = REPLAN,
    repeats: int = 3,
) -> dict:
    """`evaluate()` (plan, policy loading, scenes, rollouts, store writes, eval_info) vs a bare
    loop doing the same resets, steps, renders and policy calls on the same episodes in the same
    order (the same random-policy seeds), each side in a fresh process so that both start from
    the same state (no scenes, no warm caches, the same torch threads). The sides alternate
    `repeats` times in the order bare, harness, harness, bare, ... so a drifting machine load
    falls on both; medians are compared (a shared CPU varies by tens of percent between runs).
    Per-episode wall times of the two sides are paired too: the median paired difference says
    whether any gap sits inside the rollouts or around them."""
    bare: list[dict] = []
    harness: list[dict] = []
    for i in range(repeats):
        order = ("bare", "harness") if i % 2 == 0 else ("harness", "bare")
        for side in order:
            run = _in_fresh_process(_harness_side, side, suite_path, categories, replan)
            (bare if side == "bare" else harness).append(run)
    b = statistics.median(r["total_s"] for r in bare)
    h = statistics.median(r["total_s"] for r in harness)
    ids = sorted(bare[0]["episode_s"])
    per_b = np.median([[r["episode_s"][i] for i in ids] for r in bare], axis=0)
    per_h = np.median([[r["episode_s"][i] for i in ids] for r in harness], axis=0)
    return {
        "bare_s": b,
        "harness_s": h,
        "overhead": h / b - 1.0,
        "episodes": len(per_b),
        "bare_runs": [r["total_s"] for r in bare],
        "harness_runs": [r["total_s"] for r in harness],
        "bare_episodes_s": float(per_b.sum()),
        "harness_episodes_s": float(per_h.sum()),
        "paired_episode_ms": float(1000 * np.median(per_h - per_b)),
    }


def _in_fresh_process(fn: Any, *args: Any) -> Any:
    """`fn(*args)` in a new spawned interpreter (nothing inherited but the environment)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def _harness_side(
    side: str, suite_path: str, categories: tuple[str, ...] | None, replan: int
) -> dict[str, Any]:
    """One side of the harness benchmark, timed from before the scenes are built to after the
    last record: total seconds and each episode's wall seconds by variant id."""
    import torch

    torch.set_num_threads(1)  # what an evaluation worker runs with
    cats = list(categories) if categories else None
    return (_evaluate_side if side == "harness" else _bare_side)(suite_path, cats, replan)


def _evaluate_side(suite_path: str, cats: list[str] | None, replan: int) -> dict[str, Any]:

    tmp = Path(tempfile.mkdtemp())
    try:
        t0 = time.perf_counter()
        run_id = evaluate(
            suite_path, "random:images", tmp, "bench", {"axis": "bench"},
            categories=cats, clean_arm=False, replan=replan, progress=False,
        )  # fmt: skip
        total = time.perf_counter() - t0
        df = Store(tmp).episodes_df([run_id])
        episodes = dict(zip(df["variant_id"], df["wall_s"], strict=True))
        return {"total_s": total, "episode_s": episodes}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _bare_side(suite_path: str, cats: list[str] | None, replan: int) -> dict[str, Any]:

    t0 = time.perf_counter()
    suite = load_suite(suite_path)
    variants = [v for v, _ in plan_episodes(suite, cats, clean_arm=False)]
    pool = EnvPool(suite)
    seconds = _bare_loop(pool, variants, RandomPolicy(needs_images=True), replan)
    pool.close()
    total = time.perf_counter() - t0
    episodes = dict(zip((v.id for v in variants), seconds, strict=True))
    return {"total_s": total, "episode_s": episodes}


def _bare_loop(pool: Any, variants: list[Variant], policy: Any, replan: int) -> list[float]:
    """The rollouts of an evaluation with nothing around them: reset, render, act, step. Returns
    each episode's wall seconds (timed like `run_episode`: from its reset to its last step)."""
    seconds = []
    for v in variants:
        env = pool.get(v.task)
        t0 = time.perf_counter()
        env.reset(v)
        policy.reset(v.task, v.instruction or env.spec.instruction, v.seed)
        steps, success = 0, False
        while steps < env.max_steps and not success:
            chunk = policy.act(Observation(env.render(), env.proprio(), "", {}))
            for a in chunk[:replan]:
                success = env.step(a).success
                steps += 1
                if success or steps >= env.max_steps:
                    break
        seconds.append(time.perf_counter() - t0)
    return seconds


def worker_scaling(
    suite_path: str, task: str | None = None, categories: tuple[str, ...] | None = None
) -> dict:
    """Episodes/hour of `perturbation-suite eval --workers 1` and `--workers 2`, each a fresh
    command as a user runs it: end to end (the command's wall time: imports, worker start-up,
    scenes, shaders) and steady (from the moment every worker has finished its first episode:
    what a long evaluation runs at). Also 1 worker held to one core, the unit 2 workers on 2
    cores should double (a plain single worker rasterises on the second core through lavapipe's
    threads)."""
    out: dict[Any, Any] = {}
    for workers in (1, 2):
        wall, done = _eval_command(suite_path, workers, task, categories)
        out[workers] = {
            "episodes": len(done),
            "episodes_per_hour": 3600 * len(done) / wall,
            "steady_per_hour": _steady_rate(done, workers),
        }
    out["speedup"] = out[2]["episodes_per_hour"] / out[1]["episodes_per_hour"]
    out["steady_speedup"] = out[2]["steady_per_hour"] / out[1]["steady_per_hour"]
    one_core = {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    _, done = _eval_command(suite_path, 1, task, categories, one_core)
    out["one_core"] = {"episodes": len(done), "steady_per_hour": _steady_rate(done, 1)}
    out["steady_speedup_per_core"] = out[2]["steady_per_hour"] / out["one_core"]["steady_per_hour"]
    return out


def _eval_command(
    suite_path: str,
    workers: int,
    task: str | None,
    categories: tuple[str, ...] | None,
    env_extra: dict[str, str] | None = None,
) -> tuple[float, Any]:
    """Wall seconds of one `eval` command of the `random:images` policy (clean arm included)
    into a temporary store, and the stored episodes' finishing times."""
    import subprocess
    import sys

    tmp = Path(tempfile.mkdtemp())
    cmd = [sys.executable, "-m", "bench.cli", "eval", suite_path, "--policy", "random:images"]
    cmd += ["--results", str(tmp), "--workers", str(workers), "--name", f"workers_{workers}"]
    cmd += ["--task", task] if task else []
    for c in categories or ():
        cmd += ["--category", c]
    env = {**os.environ, "TQDM_DISABLE": "1", **(env_extra or {})}
    try:
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        wall = time.perf_counter() - t0
        return wall, Store(tmp).episodes_df()["created_at"]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _steady_rate(created_at: Any, workers: int) -> float:
    """Episodes/hour between the `workers`-th finished episode and the last one."""
    import pandas as pd

    stamps = pd.to_datetime(pd.Series(created_at), utc=True)
    t = sorted((stamps - stamps.min()).dt.total_seconds())
    if len(t) <= workers:
        return float("nan")
    return 3600 * (len(t) - workers) / max(1e-9, t[-1] - t[workers - 1])


def collection_rates(
    suite_path: str, tasks: list[str] | None = None, episodes: int = 10
) -> list[dict[str, Any]]:
    """Demos per minute per task with 1 and 2 worker processes (start-up included), and the
    bytes on disk per 100 demos at the suite's resolution."""

    suite = load_suite(suite_path)
    rows = []
    for task in tasks or list(suite.tasks):
        row: dict[str, Any] = {"task": task, "episodes": episodes}
        for workers in (1, 2):
            tmp = Path(tempfile.mkdtemp())
            try:
                report = collect(
                    suite_path, episodes, tmp, workers=workers, tasks=[task], progress=False
                )
                row[f"demos_per_min_{workers}"] = 60 * episodes / report.seconds
                row[f"failures_{workers}"] = report.failed.get(task, 0)
                size = sum(p.stat().st_size for p in (tmp / task).glob("ep_*.h5"))
                row["mb_per_100"] = size / episodes * 100 / 1e6
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        rows.append(row)
    return rows


class _PhaseClock:
    """Wall time per phase, summed: instance methods are wrapped, nothing else changes."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, phase: str, seconds: float) -> None:
        self.seconds[phase] = self.seconds.get(phase, 0.0) + seconds
        self.counts[phase] = self.counts.get(phase, 0) + 1

    def wrap(self, obj: Any, method: str, phase: Any) -> None:
        inner = getattr(obj, method)

        def timed(*args: Any, **kwargs: Any) -> Any:
            name = phase(*args) if callable(phase) else phase
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.add(name, time.perf_counter() - start)

        setattr(obj, method, timed)


def _timed_env(pool: EnvPool, task: str, clock: _PhaseClock) -> SuiteEnv:
    """The pool's (new) env of `task`, its build timed and its reset, render and step wrapped."""
    start = time.perf_counter()
    env = pool.get(task)
    clock.add("make scene", time.perf_counter() - start)
    rebuild = lambda variant: (  # noqa: E731 - the phase a reset falls in
        "reset (scene rebuilt)" if env.rebuilds_scene(variant) else "reset"
    )
    clock.wrap(env, "reset", rebuild)
    clock.wrap(env, "render", "render (2 cameras)")
    clock.wrap(env, "step", "physics step")
    return env


def eval_profile(
    suite_path: str, policy_spec: str, episodes: int = 40, replan: int = REPLAN, workers: int = 2
) -> dict[str, Any]:
    """Runs an evenly spaced sample of the suite's planned episodes (every arm, in plan order) in
    this process and times each phase; projects the whole suite on `workers` processes."""
    suite = load_suite(suite_path)
    jobs = plan_episodes(suite)
    sample = evenly_spaced(jobs, episodes)
    clock = _PhaseClock()
    start = time.perf_counter()
    policy = load_policy(policy_spec, suite)
    clock.add("load policy", time.perf_counter() - start)
    clock.wrap(policy, "act", "policy query")
    pool, envs, steps, wall = EnvPool(suite), {}, 0, 0.0
    try:
        for variant, arm in sample:
            if variant.task not in envs:
                envs[variant.task] = _timed_env(pool, variant.task, clock)
            env = envs[variant.task]
            played = variant.clean_twin() if arm == "clean" else variant
            out = run_episode(env, policy, played, replan=replan, arm=arm)
            steps, wall = steps + out.steps, wall + out.wall_s
    finally:
        pool.close()
    once = clock.seconds.get("make scene", 0.0) + clock.seconds["load policy"]
    per_episode = wall / len(sample)
    return {
        "suite_episodes": len(jobs),
        "episodes": len(sample),
        "steps": steps,
        "seconds": dict(clock.seconds),
        "counts": dict(clock.counts),
        "episode_s": per_episode,
        "start_up_s": once,
        "projected_s": len(jobs) * per_episode / workers + once,
        "workers": workers,
    }
