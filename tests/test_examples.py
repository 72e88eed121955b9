"""Every example under examples/ runs as its README documents: the `perturbation-suite` commands
of each README's bash blocks are run as written (from the repository root, with the CLI of this
interpreter, output paths under /tmp moved into the test's directory), on suites/quick.yaml or the
example's own small suite."""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from bench.policies.protocol import Observation
from bench.store import Store

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
FOLDERS = ("toy_policy", "policy_server", "custom_task", "small_grid")


def readme_commands(folder: str) -> list[list[str]]:
    """The `perturbation-suite ...` commands of the README's bash blocks, continuation lines
    joined and comment lines dropped, each split as a shell would."""
    text = (EXAMPLES / folder / "README.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        lines = [line.strip() for line in joined.splitlines()]
        commands += [shlex.split(line) for line in lines if line.startswith("perturbation-suite")]
    return commands


def as_run(command: list[str], tmp: Path, replace: dict[str, str] | None = None) -> list[str]:
    """`command` for this interpreter: the CLI as `python -m bench.cli`, every /tmp/... path and
    every relative output (`-o X`) under `tmp`, and the `replace` substitutions made."""
    out = []
    for i, arg in enumerate(command[1:]):
        for old, new in (replace or {}).items():
            arg = arg.replace(old, new)
        if arg.startswith("/tmp/"):
            arg = str(tmp / arg.removeprefix("/tmp/"))
        elif i and command[i] == "-o":
            arg = str(tmp / arg)
        out.append(arg)
    return [sys.executable, "-m", "bench.cli", *out]


def run(command: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, (
        f"{shlex.join(command)}\n{done.stdout[-3000:]}{done.stderr[-3000:]}"
    )
    return done


def test_every_example_has_a_readme_with_commands() -> None:
    assert sorted(p.name for p in EXAMPLES.iterdir() if p.is_dir()) == sorted(FOLDERS)
    for folder in FOLDERS:
        assert readme_commands(folder), folder


# -- toy_policy ----------------------------------------------------------------------------------


def test_toy_policy_reaches_for_the_observed_goal() -> None:
    spec = importlib.util.spec_from_file_location(
        "toy_policy", EXAMPLES / "toy_policy" / "toy_policy.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    policy = module.make_policy({"third_person": (64, 64), "wrist": (64, 64)}, "pd_ee_delta_pos")
    proprio = np.zeros(18, np.float32)
    proprio[7:10] = (0.0, 0.0, 0.1)  # the hand
    proprio[15:18] = (0.05, -0.02, 0.1)  # the goal: ahead along x, a little to -y
    actions = policy.act(Observation({}, proprio, "pick"))
    assert actions.shape == (8, 4) and actions.dtype == np.float32
    assert np.allclose(actions[0], (0.25, -0.1, 0.0, 1.0))
    proprio[15:18] = 0.0  # a task that does not observe its goal: hold still
    assert np.allclose(policy.act(Observation({}, proprio, "push"))[:, :3], 0.0)


def test_toy_policy_example_evaluates_as_documented(tmp_path: Path) -> None:
    commands = readme_commands("toy_policy")
    assert [c[1] for c in commands] == ["eval", "table"]
    done = run(as_run(commands[0], tmp_path))
    assert "(examples.toy_policy.toy_policy.make_policy-gain=0.5): 0/4 successes, 0 errors" in (
        done.stdout
    )
    run(as_run(commands[1], tmp_path))
    assert (tmp_path / "toy_results" / "ablation_table.md").is_file()
    episodes = Store(tmp_path / "toy_results").episodes_df()
    assert len(episodes) == 4 and set(episodes["task"]) == {"PickCube-v1"}


# -- policy_server -------------------------------------------------------------------------------


def test_policy_server_imports_only_numpy_msgpack_and_websockets() -> None:
    tree = ast.parse((EXAMPLES / "policy_server" / "server.py").read_text())
    modules = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
               for a in n.names}  # fmt: skip
    modules |= {n.module.split(".")[0] for n in ast.walk(tree)
                if isinstance(n, ast.ImportFrom) and n.module}  # fmt: skip
    third_party = modules - set(sys.stdlib_module_names) - {"__future__"}
    assert third_party == {"msgpack", "numpy", "websockets"}
    requirements = (EXAMPLES / "policy_server" / "requirements.txt").read_text().split()
    assert {r.split(">")[0] for r in requirements} == third_party


@contextmanager
def served(tmp_path: Path) -> Iterator[int]:
    """examples/policy_server/server.py in its own process, run from outside the repository with
    no PYTHONPATH (so nothing of bench is importable from the current directory); yields its
    port."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    script = EXAMPLES / "policy_server" / "server.py"
    proc = subprocess.Popen([sys.executable, str(script), "--port", "0"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # printed once listening
        found = re.fullmatch(r"serving reach-goal-server on ws://127\.0\.0\.1:(\d+)\n", line)
        assert found, line + (proc.stderr.read() if proc.poll() is not None else "")
        yield int(found.group(1))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_policy_server_example_is_evaluated_as_documented(tmp_path: Path) -> None:
    (command,) = readme_commands("policy_server")
    with served(tmp_path) as port:
        address = f"ws://127.0.0.1:{port}"
        done = run(as_run(command, tmp_path, {"ws://127.0.0.1:8000": address}))
    assert f"(ws-127.0.0.1_{port}): 0/4 successes, 0 errors" in done.stdout
    store = Store(tmp_path / "server_results")
    policy = store.runs_df().iloc[0]["config_json"]
    assert f"{address}#name=reach-goal-server,weights_hash=" in policy
    assert len(store.episodes_df()) == 4


# -- custom_task ---------------------------------------------------------------------------------


def test_custom_task_example_lists_renders_and_evaluates(tmp_path: Path) -> None:
    commands = readme_commands("custom_task")
    assert [c[1] for c in commands] == ["list", "render", "eval"]
    listed = run(as_run(commands[0], tmp_path)).stdout
    assert "RollBall-v1/layout/L3/000\tlayout\tL3" in listed and "# 9 variants" in listed
    run(as_run(commands[1], tmp_path))
    from PIL import Image

    assert Image.open(tmp_path / "layout.png").size == (4 * 64 * 3, 64 * 3)
    done = run(as_run(commands[2], tmp_path))
    assert "(random): 0/2 successes, 0 errors" in done.stdout
    episodes = Store(tmp_path / "roll_ball_results").episodes_df()
    assert set(episodes["arm"]) == {"perturbed", "clean"}
    assert set(episodes["task"]) == {"RollBall-v1"} and episodes["error"].isna().all()


# -- small_grid ----------------------------------------------------------------------------------


def test_small_grid_dry_run_plans_every_job(tmp_path: Path) -> None:
    dry = next(c for c in readme_commands("small_grid") if "--dry-run" in c)
    out = run(as_run(dry, tmp_path)).stdout
    assert "6 jobs: 6 to run" in out, out
    for job in ("collect 2 demos/task", "train default s0", "train states_16 s0", "eval oracle"):
        assert job in out, (job, out)
    assert not (tmp_path / "small_grid" / "results").exists()  # a dry run writes nothing


@pytest.mark.slow
def test_small_grid_runs_for_real_and_tabulates(tmp_path: Path) -> None:
    commands = [c for c in readme_commands("small_grid") if "--dry-run" not in c]
    assert [c[1] for c in commands] == ["run", "table"]
    run(as_run(commands[0], tmp_path), timeout=1800)
    runs = Store(tmp_path / "small_grid" / "results").runs_df()
    assert sorted(runs["name"]) == ["default", "oracle", "states_16"]
    assert set(runs["status"]) == {"done"}
    table = run(as_run(commands[1], tmp_path)).stdout
    assert "default" in table
    dry = next(c for c in readme_commands("small_grid") if "--dry-run" in c)
    again = run(as_run(dry, tmp_path)).stdout
    assert "6 jobs: 6 cached" in again.splitlines()[0], again  # the rerun finds every job done
