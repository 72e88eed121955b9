"""Grids on a three-node Ray cluster on one machine (`ray.cluster_utils.Cluster`, as Ray's own
tests do): a head with no CPU for tasks and two worker nodes of one CPU each.

Every Python process of the cluster runs an audit hook (a `sitecustomize` on its PYTHONPATH) that
refuses to open any `store.sqlite` and notes who tried: only the driver, the `run` process, may
write the results store. The drivers run as processes of their own, connected with
`--ray-address`. Every process binds to 127.0.0.1 (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0).
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_orchestration_fakes import read_log, write_grid

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # read when ray is imported: loopback only

from bench.core.errors import UserError  # noqa: E402
from bench.orchestrate.executors import SHARED_MARKER, TaskContext, check_shared_work  # noqa: E402
from bench.store import Store  # noqa: E402

pytestmark = pytest.mark.ray

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
HOOK = """
import os, sys, threading

_LOG = os.environ.get("ARPS_REFUSED_STORE_LOG")
_inside = threading.local()


def _refuse_store(event, args):
    if event not in ("open", "sqlite3.connect") or not args or getattr(_inside, "on", False):
        return
    path = args[0]
    if isinstance(path, int) or path is None:
        return
    path = os.fspath(path) if isinstance(path, os.PathLike) else path
    name = os.fsdecode(path) if isinstance(path, (str, bytes)) else str(path)
    if os.path.basename(name).startswith("store.sqlite"):
        _inside.on = True  # the note below is an open too
        try:
            with open(_LOG, "a") as f:
                f.write(f"{os.getpid()} {event} {name}\\n")
        finally:
            _inside.on = False
        raise PermissionError(f"audit hook: a Ray worker may not open {name}")


if _LOG:
    sys.addaudithook(_refuse_store)
"""
# Node deaths are noticed within about two seconds rather than Ray's default of about 30; task
# workers run at the tests' own priority (Ray's default niceness of 15 starves them on a shared
# machine, a collection then takes minutes per demonstration).
CLUSTER_CONFIG = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
                  "health_check_failure_threshold": 3, "worker_niceness": 0}  # fmt: skip


@dataclass
class ThreeNodes:
    cluster: object
    refused: Path
    """Where the audit hook notes every refused open (one line each)."""
    env: dict[str, str]
    """Environment of a driver process: the package importable, no audit hook."""

    @property
    def address(self) -> str:
        return self.cluster.address


@pytest.fixture(scope="module")
def three_nodes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ThreeNodes]:
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    hook_dir = tmp_path_factory.mktemp("audit_hook")
    (hook_dir / "sitecustomize.py").write_text(HOOK)
    refused = hook_dir / "refused.log"
    driver_path = os.pathsep.join([str(REPO), str(TESTS)])
    with pytest.MonkeyPatch.context() as mp:  # the nodes' processes inherit this environment
        mp.setenv("PYTHONPATH", os.pathsep.join([str(hook_dir), driver_path]))
        mp.setenv("ARPS_REFUSED_STORE_LOG", str(refused))
        head = {"num_cpus": 0, "_system_config": CLUSTER_CONFIG}  # no CPU: no job runs there
        cluster = Cluster(initialize_head=True, enable_token_auth=False, head_node_args=head)
        try:
            for _ in range(2):
                cluster.add_node(num_cpus=1)
            cluster.wait_for_nodes()
        except BaseException:
            cluster.shutdown()
            raise
    env = {k: v for k, v in os.environ.items() if k != "ARPS_REFUSED_STORE_LOG"}
    env.update(PYTHONPATH=driver_path, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    try:
        _check_the_hook_refuses_the_store(ray, cluster.address, hook_dir / "probe", refused)
        yield ThreeNodes(cluster, refused, env)
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()


def _check_the_hook_refuses_the_store(ray, address: str, directory: Path, refused: Path) -> None:
    """A positive control: a Ray task that opens a store.sqlite fails, and the hook notes it."""

    def connect(path: str) -> str:
        try:
            sqlite3.connect(path).close()
        except PermissionError as err:
            return str(err)
        return "opened"

    directory.mkdir()
    ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        answer = ray.get(ray.remote(num_cpus=1)(connect).remote(str(directory / "store.sqlite")))
    finally:
        ray.shutdown()
    assert "may not open" in answer, answer
    assert not (directory / "store.sqlite").exists()
    assert len(refused.read_text().splitlines()) == 1
    refused.unlink()


def run_driver(nodes: ThreeNodes, tmp_path: Path, backend: dict, rows: tuple[str, ...]):
    """Starts a grid run of the cheap jobs on the cluster as a driver process of its own."""
    args = {"grid": str(write_grid(tmp_path)), "results": str(tmp_path / "results"),
            "work": str(tmp_path / "runs"), "executor": "ray", "ray_address": nodes.address,
            "only": list(rows)}  # fmt: skip
    spec = json.dumps({"backend": {"log": str(tmp_path / "exec.log"), **backend}, "args": args})
    out = open(tmp_path / "driver.out", "w")  # noqa: SIM115 - closed with the process
    command = [sys.executable, str(TESTS / "fake_grid_driver.py"), spec]
    return subprocess.Popen(command, cwd=REPO, env=nodes.env, stdout=out, stderr=subprocess.STDOUT)


def planned_episodes(tmp_path: Path, rows: int, episodes: int) -> None:
    """Each of the `rows` evaluations is in the store once, done, with every episode once."""
    store = Store(tmp_path / "results", create=False)
    try:
        assert store.integrity_check() == "ok"
        runs = store.runs_df()
        assert len(runs) == rows and set(runs["status"]) == {"done"}, runs
        stored = store.query_df("SELECT run_id, variant_id, arm FROM episodes")
    finally:
        store.close()
    keys = Counter(map(tuple, stored.itertuples(index=False)))
    assert len(keys) == rows * 2 * episodes and set(keys.values()) == {1}


def driver_output(tmp_path: Path) -> str:
    return (tmp_path / "driver.out").read_text()[-4000:]


def test_no_ray_worker_opens_the_store_and_every_episode_is_recorded_once(
    three_nodes: ThreeNodes, tmp_path: Path
) -> None:
    # A collection, a training and two evaluations, one of them beside the collection.
    driver = run_driver(three_nodes, tmp_path, {"episodes": 3}, ("teacher_none", "oracle"))
    assert driver.wait(timeout=300) == 0, driver_output(tmp_path)
    assert not three_nodes.refused.exists(), three_nodes.refused.read_text()
    planned_episodes(tmp_path, rows=2, episodes=3)
    nodes = {name.split()[1] for event, name in read_log(tmp_path / "exec.log") if event == "node"}
    workers = {n.node_id for n in three_nodes.cluster.worker_nodes}
    assert nodes == workers  # jobs ran on both worker nodes; the head has no CPU for them
    assert (tmp_path / "results" / "jobs").is_dir()  # the driver wrote the evaluations' ledger


@pytest.mark.slow
def test_a_worker_node_lost_mid_evaluation_is_survived(
    three_nodes: ThreeNodes, tmp_path: Path
) -> None:
    """The node of a running evaluation is killed (every process of it, as a lost machine): Ray
    runs the task again on the other node, the grid finishes by itself and the store holds every
    planned episode once."""
    episodes = 10
    driver = run_driver(three_nodes, tmp_path, {"episodes": episodes, "step_s": 0.4}, ("oracle",))
    log = tmp_path / "exec.log"
    try:
        node = _node_once_episodes_recorded(log, "eval/oracle", 4, driver)
        victim = next(n for n in three_nodes.cluster.worker_nodes if n.node_id == node)
        three_nodes.cluster.remove_node(victim, allow_graceful=False)
        before = sum(event == "episode" for event, _ in read_log(log))
        assert driver.wait(timeout=240) == 0, driver_output(tmp_path)
    finally:
        if driver.poll() is None:
            driver.kill()
        three_nodes.cluster.add_node(num_cpus=1)  # two worker nodes again for the next test
        three_nodes.cluster.wait_for_nodes()
    assert before < 2 * episodes  # the node was lost in the middle of the evaluation
    entries = read_log(log)
    assert [name for event, name in entries if event == "start"] == ["eval/oracle"] * 2
    ran_on = [name.split()[1] for event, name in entries if event == "node"]
    assert ran_on[0] == node and ran_on[1] != node  # the retry ran on the surviving node
    assert not three_nodes.refused.exists(), three_nodes.refused.read_text()
    planned_episodes(tmp_path, rows=1, episodes=episodes)


@pytest.mark.slow
def test_kill_9_of_the_driver_loses_no_recorded_episode_and_the_rerun_runs_only_the_rest(
    three_nodes: ThreeNodes, tmp_path: Path
) -> None:
    """What the store held when the driver died is exactly what the rerun does not evaluate."""
    episodes = 10
    backend = {"episodes": episodes, "step_s": 0.4}
    driver = run_driver(three_nodes, tmp_path, backend, ("oracle",))
    log = tmp_path / "exec.log"
    try:
        _node_once_episodes_recorded(log, "eval/oracle", 4, driver)
    finally:
        driver.kill()
        driver.wait()
    (pid,) = [int(name.split()[1]) for event, name in read_log(log) if event == "pid"]
    _wait_gone(pid)  # Ray ends the tasks of a driver that died
    store = Store(tmp_path / "results", create=False)
    try:
        assert store.integrity_check() == "ok"
        (run_id,) = store.runs_df()["run_id"]
        kept = store.recorded_keys(run_id)
    finally:
        store.close()
    noted = [name for event, name in read_log(log) if event == "episode"]
    assert 0 < len(kept) < 2 * episodes and len(noted) < 2 * episodes  # killed mid-evaluation

    rerun = run_driver(three_nodes, tmp_path, backend, ("oracle",))
    assert rerun.wait(timeout=240) == 0, driver_output(tmp_path)
    again = [name for event, name in read_log(log) if event == "episode"][len(noted) :]
    planned = {(f"PickCube-v1/camera/L3/{i:03d}", arm) for i in range(episodes)
               for arm in ("perturbed", "clean")}  # fmt: skip
    assert sorted(again) == sorted(f"{run_id}/{v}/{a}" for v, a in planned - kept)
    assert not three_nodes.refused.exists(), three_nodes.refused.read_text()
    planned_episodes(tmp_path, rows=1, episodes=episodes)


def _wait_gone(pid: int, timeout: float = 60) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    raise AssertionError(f"task process {pid} still runs {timeout:.0f} s after its driver died")


def _node_once_episodes_recorded(log: Path, slot: str, n: int, driver: subprocess.Popen) -> str:
    """The node that runs `slot`, once its task has recorded `n` episodes."""
    deadline = time.time() + 180
    while time.time() < deadline:
        assert driver.poll() is None, "the grid ended before the node could be removed"
        entries = read_log(log)
        nodes = [name.split()[1] for event, name in entries if event == "node" and
                 name.split()[0] == slot]  # fmt: skip
        if nodes and sum(event == "episode" for event, _ in entries) >= n:
            return nodes[0]
        time.sleep(0.1)
    raise AssertionError(f"{slot} recorded no {n} episodes within 180 s")


@pytest.mark.slow
def test_the_small_grid_example_runs_on_the_cluster_and_only_the_driver_writes_the_store(
    three_nodes: ThreeNodes, tmp_path: Path
) -> None:
    """examples/small_grid/grid.yaml through the real harness (collection, two trainings, three
    evaluations) and `perturbation-suite run --executor ray --ray-address`: several minutes."""
    from bench.evaluation.evaluate import plan_episodes
    from bench.orchestrate.grid import load_grid
    from bench.suite import load_suite

    grid = REPO / "examples" / "small_grid" / "grid.yaml"
    command = [sys.executable, "-m", "bench.cli", "run", str(grid), "--executor", "ray",
               "--ray-address", three_nodes.address, "--results", str(tmp_path / "results"),
               "--work", str(tmp_path / "runs")]  # fmt: skip
    start = time.time()
    done = subprocess.run(command, cwd=REPO, env=three_nodes.env, capture_output=True, text=True)
    print(f"small grid on three nodes: {time.time() - start:.0f} s")
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert not three_nodes.refused.exists(), three_nodes.refused.read_text()
    spec = load_grid(grid)
    per_run = len(plan_episodes(load_suite(REPO / "suites" / "quick.yaml"),
                                spec.eval.categories, clean_arm=spec.eval.clean_arm))  # fmt: skip
    store = Store(tmp_path / "results", create=False)
    try:
        assert store.integrity_check() == "ok"
        runs = store.runs_df()
        episodes = store.query_df("SELECT run_id, variant_id, arm FROM episodes")
    finally:
        store.close()
    assert sorted(runs["name"]) == ["default", "oracle", "states_16"]
    assert set(runs["status"]) == {"done"}
    counts = Counter(map(tuple, episodes.itertuples(index=False)))
    assert len(counts) == 3 * per_run and set(counts.values()) == {1}
    for run_id, name in zip(runs["run_id"], runs["name"], strict=True):
        assert (tmp_path / "results" / "eval" / f"{name}-{run_id}" / "eval_info.json").is_file()


# ---------------------------------------------------------------------------------------------
# The work directory check, without a cluster.


def test_a_task_that_does_not_see_the_work_directory_fails_saying_so(tmp_path: Path) -> None:
    work = tmp_path / "runs"
    work.mkdir()
    context = TaskContext(str(work), "token-of-this-run")
    with pytest.raises(UserError, match=r"does not see the work directory .* is missing"):
        check_shared_work(context)
    (work / SHARED_MARKER).write_text("token-of-another-run\n")
    with pytest.raises(UserError, match=r"written by another run.*every node mounts"):
        check_shared_work(context)
    (work / SHARED_MARKER).write_text("token-of-this-run\n")
    check_shared_work(context)  # the driver's marker with this run's token: no error
