"""The Ray executor: a small grid of cheap jobs on a local Ray instance."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from test_orchestration_fakes import FakeBackend, read_log, write_grid

from bench.orchestrate.scheduler import RunArgs, run
from bench.store import Store

pytestmark = pytest.mark.ray


def test_grid_runs_as_ray_tasks_and_is_cached_for_the_local_executor(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    grid = write_grid(tmp_path)
    backend = FakeBackend(log=str(tmp_path / "exec.log"), fail=("train/states_64/s0",))
    common = {"grid": grid, "results": tmp_path / "results", "work": tmp_path / "runs"}
    out = io.StringIO()
    rows = ("teacher_none", "states_64", "oracle")
    summary = run(RunArgs(**common, executor="ray", only=rows), backend=backend, out=out)
    states = {summary.graph.jobs[k].slot: s for k, s in summary.states.items()}
    assert states.pop("train/states_64/s0") == "failed"
    assert states.pop("eval/states_64/s0") == "skipped"
    assert set(states.values()) == {"done"}
    assert "RuntimeError: injected failure in train/states_64/s0" in out.getvalue()
    runs = Store(tmp_path / "results", create=False).runs_df()
    assert sorted(runs["name"]) == ["oracle", "teacher_none"]
    assert set(runs["status"]) == {"done"}

    # The ledgers and outputs Ray's workers wrote are the local executor's cache too.
    backend.fail = ()
    again = run(RunArgs(**common, only=rows), backend=backend, out=io.StringIO())
    assert sorted(again.graph.jobs[k].slot for k in again.executed) == [
        "eval/states_64/s0", "train/states_64/s0"
    ]  # fmt: skip
    ran = [name for event, name in read_log(tmp_path / "exec.log") if event == "start"]
    assert len(ran) == len(set(ran)) + 1  # only the failed training started twice


class GpuNotingBackend(FakeBackend):
    """Notes, for every job, the GPUs Ray assigned to it and the device it was given."""

    def run(self, job):
        import ray

        self._note(f"gpu {job.kind} ids={ray.get_gpu_ids()} device={job.params.get('device')}")
        return super().run(job)


def test_gpus_per_train_reaches_ray_as_a_gpu_request(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    import os
    import sys

    # A local instance that declares one GPU (Ray schedules on what it is told; none is used).
    path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
    ray.init(num_cpus=2, num_gpus=1, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path}})  # fmt: skip
    try:
        backend = GpuNotingBackend(log=str(tmp_path / "exec.log"))
        args = RunArgs(grid=write_grid(tmp_path), results=tmp_path / "results",
                       work=tmp_path / "runs", executor="ray", only=("teacher_none",),
                       device="auto", gpus_per_train=0.5)  # fmt: skip
        summary = run(args, backend=backend, out=io.StringIO())
    finally:
        ray.shutdown()
    assert summary.exit_code == 0
    seen = dict(name.split(" ", 1) for event, name in read_log(tmp_path / "exec.log")
                if event == "gpu")  # fmt: skip
    assert seen["train"] == "ids=[0] device=auto"  # the GPU Ray assigned to the request
    assert seen["eval"] == seen["collect"] == "ids=[] device=None"  # they request none
