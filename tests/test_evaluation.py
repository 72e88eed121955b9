"""The rollout engine and evaluation into the results store, on the real simulator."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.evaluation.evaluate import evaluate, plan_episodes
from bench.policies.protocol import Observation
from bench.sim.rollout import run_episode
from bench.store import Store

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "suites" / "quick.yaml"


class ExplodingPolicy:
    """Raises on its third query: the episode must be stored as an error."""

    name, needs_images = "exploding", False

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self.calls = 0

    def act(self, obs: Observation) -> np.ndarray:
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("boom")
        return np.zeros((4, 4), np.float32)


class WideActionsPolicy:
    """Answers with 7-wide actions (a joint-space policy) where the suite's control mode takes 4."""

    name, needs_images, needs_privileged = "seven-wide", False, False

    def reset(self, task: str, instruction: str, seed: int) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        return np.zeros((16, 7), np.float32)


class CountingPolicy:
    """Records whether it was given images, to check render-on-demand."""

    name = "counting"

    def __init__(self, needs_images: bool) -> None:
        self.needs_images, self.with_images, self.with_state = needs_images, 0, 0

    def reset(self, task: str, instruction: str, seed: int) -> None:
        pass

    def act(self, obs: Observation) -> np.ndarray:
        self.with_images += bool(obs.images)
        self.with_state += bool(obs.privileged)
        return np.zeros((8, 4), np.float32)


def test_expert_succeeds_and_random_fails_in_domain(tmp_path, quick_suite) -> None:
    expert = evaluate(
        QUICK,
        "expert",
        tmp_path,
        "oracle",
        {"axis": "reference"},
        categories=["in_domain"],
        progress=False,
    )
    rand = evaluate(
        QUICK,
        "random",
        tmp_path,
        "random",
        {"axis": "reference"},
        categories=["in_domain"],
        progress=False,
    )
    store = Store(tmp_path)
    e, r = store.episodes_df([expert]), store.episodes_df([rand])
    n = len(quick_suite.in_domain())
    assert len(e) == len(r) == n
    assert e["success"].astype(int).sum() >= n - 1  # the expert's measured rate is >= 95 %
    assert r["success"].astype(int).sum() == 0
    assert store.run_info(expert)["status"] == "done"


def test_errors_are_recorded_as_errors(env_pool, quick_suite) -> None:
    v = quick_suite.in_domain("PushCube-v1")[0]
    out = run_episode(env_pool.get("PushCube-v1"), ExplodingPolicy(), v, replan=4)
    assert out.success is None and out.error.startswith("policy: RuntimeError: boom")
    assert out.steps == 8


def test_a_wrong_action_shape_is_the_policys_error_naming_both_shapes(
    env_pool, quick_suite
) -> None:
    """Blamed on the policy, by name, with the chunk it returned and the shape the control mode
    takes, before the simulator is handed a wrong action."""
    v = quick_suite.in_domain("PushCube-v1")[0]
    out = run_episode(env_pool.get("PushCube-v1"), WideActionsPolicy(), v)
    assert out.success is None and out.steps == 0
    assert out.error == (
        "policy: 'seven-wide' returned actions of shape (16, 7); expected [chunk, 4] (control "
        "mode pd_ee_delta_pos)"
    )


def test_render_on_demand(env_pool, quick_suite) -> None:
    v = quick_suite.in_domain("PushCube-v1")[1]
    blind, seeing = CountingPolicy(False), CountingPolicy(True)
    a = run_episode(env_pool.get("PushCube-v1"), blind, v, replan=8)
    b = run_episode(env_pool.get("PushCube-v1"), seeing, v, replan=8)
    assert blind.with_images == 0 and seeing.with_images == b.queries == a.queries


def test_simulator_state_only_for_policies_that_read_it(env_pool, quick_suite) -> None:
    """A policy without `needs_privileged` gets the state (safe default); one that declares it
    False is spared the queries."""
    v = quick_suite.in_domain("PushCube-v1")[1]
    default, spared = CountingPolicy(False), CountingPolicy(False)
    spared.needs_privileged = False
    a = run_episode(env_pool.get("PushCube-v1"), default, v, replan=8)
    b = run_episode(env_pool.get("PushCube-v1"), spared, v, replan=8)
    assert default.with_state == a.queries > 0 and spared.with_state == 0
    assert (a.steps, a.success) == (b.steps, b.success)


def test_identical_seeds_identical_outcomes(env_pool, quick_suite) -> None:
    from bench.policies.specs import RandomPolicy

    for v in quick_suite.all_variants("PushCube-v1")[:6]:
        a = run_episode(env_pool.get("PushCube-v1"), RandomPolicy(), v)
        b = run_episode(env_pool.get("PushCube-v1"), RandomPolicy(), v)
        assert (a.success, a.steps) == (b.success, b.steps)


def test_plan_pairs_every_perturbed_variant_with_its_clean_twin(quick_suite) -> None:
    jobs = plan_episodes(quick_suite)
    perturbed = [v for v, arm in jobs if arm == "perturbed" and not v.is_clean]
    clean = [v for v, arm in jobs if arm == "clean"]
    assert [v.id for v in perturbed] == [v.id for v in clean]
    assert all(v.clean_twin().seed == v.seed for v in clean)


def test_kill_and_resume_loses_and_duplicates_nothing(tmp_path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "eval",
        str(QUICK),
        "--policy",
        "random",
        "--results",
        str(tmp_path),
        "--task",
        "PushCube-v1",
        "--workers",
        "2",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    db = tmp_path / "store.sqlite"
    deadline = time.time() + 240
    while time.time() < deadline:
        if db.exists():
            with sqlite3.connect(db) as c:
                try:
                    if c.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] >= 3:
                        break
                except sqlite3.OperationalError:  # the schema is not created yet
                    pass
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(db) as c:
        before = {
            r[:2]: r for r in c.execute("SELECT variant_id, arm, success, steps FROM episodes")
        }
    total = len(
        plan_episodes(__import__("bench.suite").suite.load_suite(QUICK), tasks=["PushCube-v1"])
    )
    assert 3 <= len(before) < total
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    store = Store(tmp_path)
    assert store.integrity_check() == "ok"
    rows = store.episodes_df()
    assert len(rows) == total and not rows.duplicated(["variant_id", "arm"]).any()
    after = {(r.variant_id, r.arm): r for r in rows.itertuples()}
    for key, (_, _, success, steps) in before.items():  # nothing recorded was changed
        assert (after[key].success, after[key].steps) == (success, steps)


def test_eval_info_matches_the_store(tmp_path) -> None:
    run_id = evaluate(
        QUICK,
        "random",
        tmp_path,
        "random",
        {"axis": "reference"},
        tasks=["PushCube-v1"],
        categories=["in_domain", "light"],
        progress=False,
    )
    files = list((tmp_path / "eval").glob("*/eval_info.json"))
    assert len(files) == 1
    info = json.loads(files[0].read_text())
    df = Store(tmp_path).episodes_df([run_id])
    assert len(info["per_episode"]) == len(df)
    overall = info["overall"]["all"]
    assert overall["n_episodes"] == len(df)
    assert overall["n_success"] == int(df["success"].fillna(0).astype(int).sum())
    light = [g for g in info["per_group"] if g["group"] == "light" and g["arm"] == "perturbed"]
    rows = df[(df.category == "light") & (df.arm == "perturbed")]
    assert light[0]["n_episodes"] == len(rows)
    lo, hi = light[0]["ci95"]
    assert 0 <= lo <= light[0]["success_rate"] <= hi <= 1
