"""The orchestrator: job graph and keys, caching and its explanations, failure isolation, the
progress view, and kill -9 in the middle of a grid run."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from test_orchestration_fakes import GRID, FakeBackend, read_log, write_grid

from bench.cli import main as cli_main
from bench.core.errors import ConfigError, UserError
from bench.orchestrate.executors import Bar, _parse_event
from bench.orchestrate.grid import load_grid
from bench.orchestrate.jobs import JobGraph, Layout, PlanSettings, build_graph
from bench.orchestrate.runners import TRAIN_STATE
from bench.orchestrate.scheduler import JobView, RunArgs, format_bar, run
from bench.store import Store

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent


def backend(tmp_path: Path, **kw) -> FakeBackend:
    return FakeBackend(log=str(tmp_path / "exec.log"), **kw)


def args(tmp_path: Path, grid: Path, **kw) -> RunArgs:
    return RunArgs(grid=grid, results=tmp_path / "results", work=tmp_path / "runs", **kw)


def graph_of(tmp_path: Path, grid_text: str = GRID, **kw) -> JobGraph:
    grid = load_grid(write_grid(tmp_path, grid_text))
    settings = PlanSettings(grid, "quick", Path(grid.suite), Layout(tmp_path / "w", tmp_path / "r"))
    return build_graph(settings, backend(tmp_path, **kw))


def by_slot(graph: JobGraph) -> dict[str, str]:
    return {job.slot: key for key, job in graph.jobs.items()}


def starts(log: list[tuple[str, str]]) -> list[str]:
    return [name for event, name in log if event == "start"]


# ---------------------------------------------------------------------------------------------
# The graph.


def test_graph_chains_collect_teacher_cache_train_eval(tmp_path: Path) -> None:
    graph = graph_of(tmp_path)
    jobs = {job.slot: job for job in graph.jobs.values()}
    assert sorted(jobs) == sorted([
        "collect", "teacher/jepa-mini", "cache/jepa-mini", "train/default/s0", "eval/default/s0",
        "train/teacher_none/s0", "eval/teacher_none/s0", "train/states_16/s0", "eval/states_16/s0",
        "train/states_64/s0", "eval/states_64/s0", "eval/oracle",
    ])  # fmt: skip
    key = by_slot(graph)
    assert jobs["teacher/jepa-mini"].deps == (key["collect"],)
    assert jobs["cache/jepa-mini"].deps == (key["teacher/jepa-mini"],)
    assert jobs["train/default/s0"].deps == (key["collect"], key["cache/jepa-mini"])
    assert jobs["train/teacher_none/s0"].deps == (key["collect"],)  # no teacher, no cache
    assert jobs["eval/default/s0"].deps == (key["train/default/s0"],)
    assert jobs["eval/oracle"].deps == () and jobs["eval/oracle"].params["policy"] == "expert"
    config = jobs["eval/states_16/s0"].params["config"]
    assert config["axis"] == "state_capacity" and config["row"] == "states_16"
    assert config["job"] == key["eval/states_16/s0"] and config["seed"] == 0
    order = list(graph.jobs)  # dependencies come first
    assert all(order.index(d) < order.index(k) for k, j in graph.jobs.items() for d in j.deps)
    assert [(row.name, seed) for row, seed, _ in graph.evals][-1] == ("oracle", None)


def test_changing_one_axis_value_changes_only_the_jobs_that_depend_on_it(tmp_path: Path) -> None:
    before = by_slot(graph_of(tmp_path))
    edited = GRID.replace("{{name: states_16, num_state_tokens: 16}}",
                          "{{name: states_16, num_state_tokens: 24}}")  # fmt: skip
    after = by_slot(graph_of(tmp_path, edited))
    changed = {slot for slot in before if before[slot] != after[slot]}
    assert changed == {"train/states_16/s0", "eval/states_16/s0"}


def test_keys_follow_code_versions_and_demo_counts(tmp_path: Path) -> None:
    base = by_slot(graph_of(tmp_path))
    eval_code = by_slot(graph_of(tmp_path, code={"eval": "v2"}))
    assert {s for s in base if base[s] != eval_code[s]} == {s for s in base if s.startswith("eval")}
    train_code = by_slot(graph_of(tmp_path, code={"train": "v2"}))
    assert {s for s in base if base[s] != train_code[s]} == {
        s for s in base if s.startswith(("train", "eval")) and s != "eval/oracle"
    }
    more_demos = by_slot(graph_of(tmp_path, GRID.replace("quick: 3", "quick: 4")))
    assert {s for s in base if base[s] == more_demos[s]} == {"eval/oracle"}


def test_eval_replan_reaches_every_eval_job_and_its_key(tmp_path: Path) -> None:
    base = graph_of(tmp_path)
    assert all(j.params["replan"] == 8 for j in base.jobs.values() if j.kind == "eval")
    replan4 = graph_of(tmp_path, GRID.replace("{{workers: 1}}", "{{workers: 1, replan: 4}}"))
    assert all(j.params["replan"] == 4 for j in replan4.jobs.values() if j.kind == "eval")
    before, after = by_slot(base), by_slot(replan4)
    assert {s for s in before if before[s] != after[s]} == {
        s for s in before if s.startswith("eval")
    }


def test_only_selects_rows_and_what_they_need(tmp_path: Path) -> None:
    grid = load_grid(write_grid(tmp_path))
    layout = Layout(tmp_path / "w", tmp_path / "r")
    settings = PlanSettings(grid, "quick", Path(grid.suite), layout, only=("teacher_none",))
    slots = {j.slot for j in build_graph(settings, backend(tmp_path)).jobs.values()}
    assert slots == {"collect", "train/teacher_none/s0", "eval/teacher_none/s0"}
    settings.only = ("reference",)
    assert {j.slot for j in build_graph(settings, backend(tmp_path)).jobs.values()} == {
        "eval/oracle"
    }
    settings.only = ("nope",)
    with pytest.raises(UserError, match="no such row or axis"):
        build_graph(settings, backend(tmp_path))


def test_seeds_option_replaces_the_grid_seeds_and_keeps_shared_jobs(tmp_path: Path) -> None:
    grid = load_grid(write_grid(tmp_path))
    layout = Layout(tmp_path / "w", tmp_path / "r")
    base = build_graph(PlanSettings(grid, "quick", Path(grid.suite), layout), backend(tmp_path))
    settings = PlanSettings(grid, "quick", Path(grid.suite), layout, seeds=(3, 4))
    other = build_graph(settings, backend(tmp_path))
    trained = {s.rsplit("/", 1)[1] for s in by_slot(other) if s.startswith("train/")}
    assert trained == {"s3", "s4"}
    assert by_slot(other)["collect"] == by_slot(base)["collect"]  # same demonstrations
    with pytest.raises(UserError, match="--seeds 1,1: expected distinct"):
        run(args(tmp_path, write_grid(tmp_path), seeds=(1, 1), dry_run=True), backend(tmp_path))


def test_grid_train_ema_reaches_every_train_job_and_its_key(tmp_path: Path) -> None:
    base = graph_of(tmp_path)
    ema = graph_of(tmp_path, GRID.replace("axes:", "train: {{quick: {{ema: true}}}}\naxes:", 1))
    trains = [j for j in ema.jobs.values() if j.kind == "train"]
    assert trains and all(j.params["switches"]["ema"] is True for j in trains)
    before, after = by_slot(base), by_slot(ema)
    assert {s for s in before if before[s] != after[s]} == {
        s for s in before if s.startswith(("train", "eval/")) and "oracle" not in s
    }


def test_an_invalid_resolved_config_names_the_grid_row(tmp_path: Path) -> None:
    text = GRID.replace("{{name: teacher_none, teacher: none}}",
                        "{{name: teacher_none, teacher: none, extract_layer: last}}")  # fmt: skip
    b = backend(tmp_path)
    b.resolve_train = lambda profile, config: (_ for _ in ()).throw(  # type: ignore[method-assign]
        ConfigError("--set", "extract_layer", "layer 9 is beyond the depth")
    )
    grid = load_grid(write_grid(tmp_path, text))
    settings = PlanSettings(grid, "quick", Path(grid.suite), Layout(tmp_path / "w", tmp_path / "r"))
    with pytest.raises(ConfigError) as err:
        build_graph(settings, b)
    assert err.value.file == str(grid.path) and err.value.field == "defaults"
    assert "extract_layer: layer 9" in err.value.expected


# ---------------------------------------------------------------------------------------------
# Running, caching and explaining.


def test_run_then_rerun_is_cached_and_a_change_reruns_only_its_jobs(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    b = backend(tmp_path)
    out = io.StringIO()
    first = run(args(tmp_path, grid), backend=b, out=out)
    assert first.exit_code == 0 and set(first.states.values()) == {"done"}
    assert len(starts(read_log(tmp_path / "exec.log"))) == 12
    assert "next: perturbation-suite table --results" in out.getvalue()
    store = Store(tmp_path / "results", create=False)
    runs = store.runs_df()
    assert sorted(runs["name"]) == ["default", "oracle", "states_16", "states_64", "teacher_none"]
    assert set(runs["status"]) == {"done"}
    assert json.loads(runs["config_json"].iloc[0])["axis"]
    manifest = json.loads((tmp_path / "results" / "grid.json").read_text())
    assert {r["name"]: r["state"] for r in manifest["rows"]}["oracle"] == "done"
    assert set(manifest["rows"][0]["run_id"] for _ in [0]) <= set(runs["run_id"])

    second = run(args(tmp_path, grid), backend=b, out=io.StringIO())
    assert set(second.states.values()) == {"cached"} and second.executed == []
    assert len(starts(read_log(tmp_path / "exec.log"))) == 12  # nothing ran again

    grid.write_text(grid.read_text().replace("num_state_tokens: 16", "num_state_tokens: 24"))
    plan = io.StringIO()
    dry = run(args(tmp_path, grid, dry_run=True), backend=b, out=plan)
    text = plan.getvalue()
    assert sorted(dry.states.values()).count("run") == 2
    line = next(li for li in text.splitlines() if "train states_16 s0" in li)
    assert "will run" in line and "inputs changed: config.num_state_tokens: 16 -> 24" in line
    assert "cached" in next(li for li in text.splitlines() if "train states_64 s0" in li)
    assert "output exists:" in text
    assert len(starts(read_log(tmp_path / "exec.log"))) == 12  # a dry run runs nothing

    third = run(args(tmp_path, grid), backend=b, out=io.StringIO())
    assert sorted(third.graph.jobs[k].slot for k in third.executed) == [
        "eval/states_16/s0", "train/states_16/s0"
    ]  # fmt: skip


def test_one_slot_evaluates_each_checkpoint_before_training_the_next_seed_by_seed(
    tmp_path: Path,
) -> None:
    """A grid stopped part-way keeps what it finished: every checkpoint is evaluated as soon as
    it exists, and every row's seed 0 is trained before any row's seed 1."""
    text = GRID.replace("seeds: [0]", "seeds: [0, 1]")
    text = text.replace("    - {{name: states_64, num_state_tokens: 64}}\n", "")
    grid = write_grid(tmp_path, text)
    summary = run(args(tmp_path, grid, jobs=1), backend=backend(tmp_path), out=io.StringIO())
    assert set(summary.states.values()) == {"done"}
    order = starts(read_log(tmp_path / "exec.log"))
    assert order[:3] == ["collect", "teacher/jepa-mini", "cache/jepa-mini"]
    assert order[3] == "eval/oracle"  # ready from the start, before any training
    trains = [slot for slot in order if slot.startswith("train/")]
    assert [slot.rsplit("/", 1)[1] for slot in trains] == ["s0"] * 3 + ["s1"] * 3
    for train in trains:  # the evaluation of a checkpoint follows its training at once
        assert order[order.index(train) + 1] == train.replace("train/", "eval/")


def test_a_stopped_training_resumes_before_fresh_ones_of_lower_seeds(tmp_path: Path) -> None:
    """Rows added to a grid after a stop do not hold back a training left part-way: with one
    slot, the partial seed-1 training resumes before the new row's seed 0 starts."""
    grid = write_grid(tmp_path, GRID.replace("seeds: [0]", "seeds: [0, 1]"))
    first = backend(tmp_path, fail=("eval/default/s1",))  # so the checkpoint is still needed
    # One slot in both runs: the thread count (cores / jobs) is part of a training's host class.
    run(args(tmp_path, grid, only=("default",), jobs=1), backend=first, out=io.StringIO())
    partial = next((tmp_path / "runs" / "train").glob("default_s1-*"))
    (partial / "DONE").unlink()
    (partial / TRAIN_STATE).write_text("2")  # as if stopped after its step-2 checkpoint
    (tmp_path / "exec.log").unlink()
    b = backend(tmp_path)
    run(args(tmp_path, grid, only=("default", "teacher_none"), jobs=1), backend=b,
        out=io.StringIO())  # fmt: skip
    trains = [slot for slot in starts(read_log(tmp_path / "exec.log")) if slot.startswith("train/")]
    assert trains == ["train/default/s1", "train/teacher_none/s0", "train/teacher_none/s1"]


def test_unneeded_upstream_jobs_are_not_rerun(tmp_path: Path) -> None:
    """Demos deleted after training: the cached checkpoints need no new collection."""
    grid = write_grid(tmp_path)
    b = backend(tmp_path)
    run(args(tmp_path, grid, only=("teacher_none",)), backend=b, out=io.StringIO())
    for data_dir in (tmp_path / "runs" / "data").iterdir():
        (data_dir / "meta.json").unlink()
    summary = run(args(tmp_path, grid, only=("teacher_none",)), backend=b, out=io.StringIO())
    collect = next(k for k, j in summary.graph.jobs.items() if j.kind == "collect")
    assert summary.states[collect] == "unneeded" and summary.executed == []


def test_partial_outputs_are_resumed(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    b = backend(tmp_path, fail=("eval/default/s0",))
    run(args(tmp_path, grid, only=("default",)), backend=b, out=io.StringIO())
    train_dir = next((tmp_path / "runs" / "train").iterdir())
    (train_dir / "DONE").unlink()
    (train_dir / TRAIN_STATE).write_text("2")  # as if killed after its step-2 checkpoint
    plan = io.StringIO()
    run(args(tmp_path, grid, only=("default",), dry_run=True), backend=b, out=plan)
    line = next(li for li in plan.getvalue().splitlines() if "train default s0" in li)
    assert "will resume" in line and "partial output: unfinished checkpoint" in line


def test_a_failed_job_skips_its_dependents_and_nothing_else(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    b = backend(tmp_path, fail=("train/states_16/s0",), crash=("train/states_64/s0",))
    out = io.StringIO()
    rows = ("state_capacity", "teacher_none")
    summary = run(args(tmp_path, grid, only=rows), backend=b, out=out)
    states = {summary.graph.jobs[k].slot: s for k, s in summary.states.items()}
    assert states.pop("train/states_16/s0") == "failed"
    assert states.pop("train/states_64/s0") == "failed"
    assert states.pop("eval/states_16/s0") == "skipped"
    assert states.pop("eval/states_64/s0") == "skipped"
    assert set(states.values()) == {"done"}
    assert summary.exit_code == 1
    text = out.getvalue()
    assert "RuntimeError: injected failure in train/states_16/s0" in text
    assert "worker died (exit code 3)" in text
    assert "dependency failed: train states_16 s0" in text
    log = next((tmp_path / "runs" / "logs").glob("train_states_16_s0-*.log")).read_text()
    assert "Traceback" in log and "injected failure" in log

    b.fail, b.crash = (), ()
    again = run(args(tmp_path, grid, only=rows), backend=b, out=io.StringIO())
    assert again.exit_code == 0
    assert sorted(again.graph.jobs[k].slot for k in again.executed) == [
        "eval/states_16/s0", "eval/states_64/s0", "train/states_16/s0", "train/states_64/s0"
    ]  # fmt: skip


def test_evaluations_reuse_warm_workers_and_other_jobs_get_fresh_ones(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    b = backend(tmp_path, fail=("eval/states_16/s0",))
    summary = run(args(tmp_path, grid, jobs=2), backend=b, out=io.StringIO())
    states = {summary.graph.jobs[k].slot: s for k, s in summary.states.items()}
    assert states.pop("eval/states_16/s0") == "failed"
    assert set(states.values()) == {"done"}
    log = read_log(tmp_path / "exec.log")
    pids = [name.rsplit(" ", 1) for event, name in log if event == "pid"]
    evals = [(slot, int(pid)) for slot, pid in pids if slot.startswith("eval/")]
    others = [int(pid) for slot, pid in pids if not slot.startswith("eval/")]
    eval_pids = [pid for _, pid in evals]
    assert len(evals) == 5 and len(set(eval_pids)) < len(evals)  # some worker ran two or more
    assert len(set(others)) == len(others)  # one process per collect / teacher / cache / train
    assert not set(others) & set(eval_pids)
    failed_pid = dict(evals)["eval/states_16/s0"]
    after = [slot for slot, pid in evals[[s for s, _ in evals].index("eval/states_16/s0") + 1 :]
             if pid == failed_pid]  # fmt: skip
    assert after == []  # the worker of a failed job took no further job


def test_manifest_keeps_the_rows_of_earlier_partial_runs(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    b = backend(tmp_path)
    run(args(tmp_path, grid, only=("teacher_none",)), backend=b, out=io.StringIO())
    run(args(tmp_path, grid, only=("oracle",)), backend=b, out=io.StringIO())
    manifest = json.loads((tmp_path / "results" / "grid.json").read_text())
    rows = {(r["name"], r["seed"]): r for r in manifest["rows"]}
    assert list(rows) == [("teacher_none", 0), ("oracle", None)]  # in the grid's order
    runs = set(Store(tmp_path / "results", create=False).runs_df()["run_id"])
    assert {r["run_id"] for r in rows.values()} == runs
    assert rows[("oracle", None)]["policy"] == "expert"


def test_manifest_keeps_its_rows_when_the_same_grid_runs_from_another_checkout(
    tmp_path: Path,
) -> None:
    """Two clones hold `suites/grid.yaml` at different absolute paths: a run from the second
    continues the first's manifest instead of starting a new one."""
    grids = []
    for clone in ("clone_a", "clone_b"):
        (tmp_path / clone / "suites").mkdir(parents=True)
        grids.append(write_grid(tmp_path / clone / "suites"))
    b = backend(tmp_path)
    run(args(tmp_path, grids[0], only=("teacher_none",)), backend=b, out=io.StringIO())
    run(args(tmp_path, grids[1], only=("oracle",)), backend=b, out=io.StringIO())
    manifest = json.loads((tmp_path / "results" / "grid.json").read_text())
    assert [(r["name"], r["seed"]) for r in manifest["rows"]] == [("teacher_none", 0),
                                                                  ("oracle", None)]  # fmt: skip
    assert manifest["grid"] == str(grids[1])  # the latest run's file
    other = tmp_path / "elsewhere" / "grid.yaml"  # not under a suites/ folder: another grid
    other.parent.mkdir()
    other.write_text(grids[0].read_text())
    run(args(tmp_path, other, only=("oracle",)), backend=b, out=io.StringIO())
    manifest = json.loads((tmp_path / "results" / "grid.json").read_text())
    assert [r["name"] for r in manifest["rows"]] == ["oracle"]


def test_a_second_run_on_the_same_work_dir_is_refused(tmp_path: Path) -> None:
    import fcntl

    (tmp_path / "runs").mkdir()
    with open(tmp_path / "runs" / ".run.lock", "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        with pytest.raises(UserError, match="in use by a running"):
            run(args(tmp_path, write_grid(tmp_path)), backend=backend(tmp_path), out=io.StringIO())


def test_cli_dry_run_with_the_harness_backend(tmp_path: Path, capsys) -> None:
    grid = str(REPO / "suites/ablations/arps.yaml")
    dirs = ["--results", str(tmp_path / "r"), "--work", str(tmp_path / "w")]
    code = cli_main(["run", grid, "--dry-run", "--only", "oracle", *dirs])
    out = capsys.readouterr().out
    assert code == 0
    assert "1 jobs: 1 to run" in out and "will run" in out and "eval oracle" in out
    assert not (tmp_path / "w").exists()  # a dry run writes nothing
    bad = tmp_path / "bad.yaml"
    bad.write_text(GRID.format(suite="x").replace("num_state_tokens: 64", "num_state_tokens: -4"))
    assert cli_main(["run", str(bad), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "axes.state_capacity[1].num_state_tokens" in err and str(bad) in err


# ---------------------------------------------------------------------------------------------
# The view.


def test_progress_view_plain_lines_and_live_render(tmp_path: Path) -> None:
    graph = graph_of(tmp_path)
    key = next(iter(graph.jobs))
    stream = io.StringIO()  # not a terminal: plain lines
    view = JobView(graph, stream)
    states = dict.fromkeys(graph.jobs, "queued")
    view.start(states)
    states[key] = "running"
    view.changed(key, "running", "log: x")
    view.progress(key, [Bar("demos", 3, 6, "episodes", time.time() - 65.0)])
    view.close()
    assert stream.getvalue().strip().endswith("running  collect 3 demos/task  log: x")
    assert "\x1b[" not in stream.getvalue()

    live = JobView(graph, io.StringIO(), live=True)
    live.start(states)
    live.progress(key, [Bar("demos", 3, 6, "episodes", time.time() - 65.0)])
    lines = live.render(width=90, height=8)
    assert lines[0].startswith("jobs 12: 1 running, 11 queued, 0 done")
    assert "collect 3 demos/task" in lines[1] and "3/6 episodes 1m05s" in lines[1]
    assert lines[-1] == "  ... 6 more" and len(lines) == 8
    assert all(len(li) <= 90 for li in lines)
    assert format_bar(Bar("", 5, None, "it", time.time() - 3.2), 10) == "5 it 3s"
    assert format_bar(Bar("x", 5, 10, "it", time.time() - 3.2), 4) == "x: [##..] 5/10 it 3s"


def test_job_progress_bars_reach_the_view(tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    seen: list[tuple[str, str]] = []
    original = JobView.progress

    def record(self, key, bars):  # type: ignore[no-untyped-def]
        seen.extend((self.graph.jobs[key].kind, b.unit) for b in bars)
        original(self, key, bars)

    JobView.progress = record  # type: ignore[method-assign]
    try:
        b = backend(tmp_path, step_s=0.3, train_steps=4, episodes=2)
        run(args(tmp_path, grid, only=("teacher_none",)), backend=b, out=io.StringIO())
    finally:
        JobView.progress = original  # type: ignore[method-assign]
    assert ("train", "steps") in seen and ("eval", "episodes") in seen


def test_garbled_worker_messages_fail_the_job_not_the_run() -> None:
    assert _parse_event(b'["done", "k", {"run_id": "r"}]', "k") == ("done", "k", {"run_id": "r"})
    assert _parse_event(b'["progress", "k", [{"n": 1}]]', "k") == ("progress", "k", [])
    kind, key, why = _parse_event(b'["done", "k", {"run', "k")
    assert (kind, key) == ("failed", "k") and "unreadable message" in why


# ---------------------------------------------------------------------------------------------
# Interruptions: Ctrl-C and kill -9.

RUNNER = """
import sys
from pathlib import Path
from test_orchestration_fakes import FakeBackend
from bench.orchestrate.scheduler import RunArgs, run
tmp = Path(sys.argv[1])
backend = FakeBackend(log=str(tmp / "exec.log"), step_s=0.12, train_steps=6, episodes=4)
try:
    summary = run(RunArgs(grid=tmp / "grid.yaml", results=tmp / "results", work=tmp / "runs"),
                  backend=backend)
except KeyboardInterrupt:
    sys.exit(130)
sys.exit(summary.exit_code)
"""


def _default_sigint() -> None:
    """Run in the child before exec: SIGINT back to its default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_runner(tmp_path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(REPO)])}
    # A shell's background job starts with SIGINT ignored, and Python then never turns it into
    # KeyboardInterrupt: restore the default so the Ctrl-C test means the same everywhere.
    return subprocess.Popen([sys.executable, "-c", RUNNER, str(tmp_path)], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=_default_sigint)  # fmt: skip


def _wait_for_an_evaluation(proc: subprocess.Popen, log_path: Path) -> None:
    """Returns once some jobs (a training among them) have finished and an evaluation is
    recording episodes."""
    deadline = time.time() + 120
    while time.time() < deadline:
        log = read_log(log_path)
        finished = [n for e, n in log if e == "finish"]
        started = [i for i, (e, n) in enumerate(log) if e == "start" and n.startswith("eval")]
        # Early in an evaluation (at most 2 of its 8 episodes), so it cannot finish in the half
        # second its worker may outlive the orchestrator.
        since = log[started[-1] :] if started else []
        early = 1 <= sum(e == "episode" for e, _ in since) <= 2
        if any(n.startswith("train") for n in finished) and early and log[-1][0] == "episode":
            return
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        time.sleep(0.05)
    pytest.fail("the grid run never reached an evaluation")


def _assert_log_is_still(log_path: Path) -> None:
    size = log_path.stat().st_size
    time.sleep(1.0)
    assert log_path.stat().st_size == size, "a worker outlived its orchestrator"


def test_ctrl_c_stops_every_job_and_says_how_to_continue(tmp_path: Path) -> None:
    write_grid(tmp_path)
    proc = _start_runner(tmp_path)
    _wait_for_an_evaluation(proc, tmp_path / "exec.log")
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert "run the same command again to continue" in out.decode()
    _assert_log_is_still(tmp_path / "exec.log")


def test_kill_9_then_rerun_redoes_no_finished_job_and_loses_no_episode(tmp_path: Path) -> None:
    write_grid(tmp_path)
    log_path = tmp_path / "exec.log"
    proc = _start_runner(tmp_path)
    _wait_for_an_evaluation(proc, log_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(1.5)  # the workers notice their orchestrator is gone and stop themselves
    _assert_log_is_still(log_path)

    before = read_log(log_path)
    finished_before = {n for e, n in before if e == "finish"}
    episodes_before = [n for e, n in before if e == "episode"]
    assert finished_before and episodes_before
    interrupted = set(starts(before)) - finished_before
    assert any(slot.startswith("eval") for slot in interrupted)  # killed mid-evaluation

    rerun = _start_runner(tmp_path)
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err.decode()
    after = read_log(log_path)[len(before) :]
    assert not finished_before & set(starts(after)), "a finished job ran again"
    # Every episode was recorded exactly once across both runs (none redone, none lost).
    recorded = Counter(n for e, n in read_log(log_path) if e == "episode")
    assert max(recorded.values()) == 1
    store = Store(tmp_path / "results", create=False)
    episodes = store.episodes_df()
    assert len(episodes) == 5 * 4 * 2  # 5 evaluated rows x 4 variants x 2 arms
    assert not episodes.duplicated(["run_id", "variant_id", "arm"]).any()
    assert set(store.runs_df()["status"]) == {"done"}
    assert len(recorded) >= len(episodes) - 1  # at most the one in flight went unlogged
