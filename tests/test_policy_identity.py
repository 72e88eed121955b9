"""A policy's code is part of its run's identity, and a policy can be given by file path.

An import-path policy's identity holds the hash of its module's source and of the modules it
imports from its own directory, so editing the policy makes a new run instead of silently
resuming the old one's stored episodes; `eval` always says how many episodes it found stored and
how many it evaluated. The end-to-end test runs the real CLI in fresh processes, as a user edits
a file between two commands (a module is imported once per process).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from spec_checks import eval_args

from bench.cli import main
from bench.commands.evaluation import EXIT_EPISODE_ERRORS
from bench.core.errors import UserError
from bench.policies.specs import load_policy, parse_import_spec, policy_identity, source_hash

REPO = Path(__file__).resolve().parent.parent

POLICY = """\
import numpy as np

from {helper} import ACTION_SHAPE


class StillPolicy:
    name = "still"
    needs_images = False
    needs_privileged = False

    def reset(self, task, instruction, seed):
        pass

    def act(self, obs):
        return np.zeros(ACTION_SHAPE, np.float32)


def make_policy(image_sizes, control_mode, **options):
    return StillPolicy()
"""


def write_policy(folder: Path, shape: tuple[int, ...], helper: str = "policy_shapes") -> Path:
    """`my_policy.py` beside the module it imports its action shape from."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{helper}.py").write_text(f"ACTION_SHAPE = {shape!r}\n")
    path = folder / "my_policy.py"
    path.write_text(POLICY.format(helper=helper))
    return path


def test_the_source_hash_follows_the_module_and_its_local_imports(tmp_path: Path) -> None:
    path = write_policy(tmp_path / "pkg", (8, 4))
    (tmp_path / "pkg" / "unrelated.py").write_text("X = 1\n")
    first = source_hash(path)
    (tmp_path / "pkg" / "unrelated.py").write_text("X = 2\n")  # not imported: same code
    assert source_hash(path) == first
    (tmp_path / "pkg" / "policy_shapes.py").write_text("ACTION_SHAPE = (4,)\n")  # imported
    second = source_hash(path)
    assert second != first
    path.write_text(path.read_text() + "\n# a comment is an edit too\n")
    assert source_hash(path) not in (first, second)


def test_relative_and_package_imports_are_followed(tmp_path: Path) -> None:
    package = tmp_path / "mypkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "weights.py").write_text("W = 1\n")
    (package / "common.py").write_text("from .sub import weights\n")
    policy = package / "policy.py"
    policy.write_text("from . import common\nimport numpy\n")
    before = source_hash(policy)
    (package / "sub" / "weights.py").write_text("W = 2\n")  # two imports away
    assert source_hash(policy) != before


def test_a_policy_by_file_path_works_from_any_directory(tmp_path: Path, quick_suite,
                                                        monkeypatch) -> None:  # fmt: skip
    path = write_policy(tmp_path / "policies", (8, 4), helper="shapes_by_path")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    spec = "../policies/my_policy.py:make_policy"
    policy = load_policy(spec, quick_suite)
    assert policy.name == "still" and policy.act(None).shape == (8, 4)  # its sibling was found
    identity = policy_identity(spec, policy)
    assert identity == f"import:my_policy:make_policy@{source_hash(path)}"
    monkeypatch.delitem(sys.modules, "my_policy")
    monkeypatch.delitem(sys.modules, "shapes_by_path")


def test_the_file_form_parses_its_path_module_and_options() -> None:
    spec = parse_import_spec("some/dir/my_policy.py:make_policy?speed=0.5")
    assert spec is not None and spec.path == Path("some/dir/my_policy.py")
    assert (spec.module, spec.attr, spec.options) == ("my_policy", "make_policy", {"speed": "0.5"})
    assert spec.canonical == "my_policy:make_policy?speed=0.5"  # where it lies is not its identity
    with pytest.raises(UserError, match="my-policy.py is not a Python module name"):
        parse_import_spec("my-policy.py:make_policy")


def test_a_missing_policy_names_both_ways_to_give_one(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserError) as module_form:
        load_policy("no_such_policy_xyz:make_policy", object())  # type: ignore[arg-type]
    assert "no module named 'no_such_policy_xyz'" in str(module_form.value)
    assert "path/to/no_such_policy_xyz.py:make_policy" in str(module_form.value)
    assert "PYTHONPATH" in str(module_form.value)
    with pytest.raises(UserError, match=r"lost/my_policy\.py: expected a Python file \(no such "):
        load_policy("lost/my_policy.py:make_policy", object())  # type: ignore[arg-type]


def test_an_explicit_name_starts_a_new_run(tmp_path: Path, capsys, monkeypatch) -> None:
    """A resumed run says so; `--name` makes another run, as the message tells."""
    args = ["eval", "suites/quick.yaml", "--policy", "random", "--task", "PushCube-v1",
            "--category", "in_domain", "--results", str(tmp_path)]  # fmt: skip
    monkeypatch.chdir(REPO)
    assert main(args) == 0
    first = capsys.readouterr().out
    assert re.search(r"^0 episodes stored, 4 evaluated \(new run \w+\)$", first, re.M), first
    assert main(args) == 0
    again = capsys.readouterr().out
    run_id = re.search(r"\(new run (\w+)\)", first)[1]  # type: ignore[index]
    assert (
        f"4 episodes stored, 0 evaluated (resumed run {run_id}; pass --name to start a new run)"
        in again
    )
    assert main([*args, "--name", "second"]) == 0
    named = capsys.readouterr().out
    assert "0 episodes stored, 4 evaluated (new run" in named and run_id not in named


def _cli(args: list[str], pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(pythonpath), str(REPO)])}
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


@pytest.mark.slow
def test_fixing_a_policy_file_makes_the_same_command_evaluate_it_again(tmp_path: Path) -> None:
    """The issue's bar: a policy returning the wrong action shape fails every episode (exit 3);
    once its file is fixed, the same command, without --retry-errors, evaluates it (exit 0)."""
    folder = tmp_path / "mine"
    write_policy(folder, (4,))  # a flat vector where [chunk, 4] is expected
    args = [*eval_args("my_policy:make_policy", tmp_path / "results"), "--no-progress"]
    broken = _cli(args, folder)
    assert broken.returncode == EXIT_EPISODE_ERRORS, broken.stdout + broken.stderr
    assert "0/4 successes, 4 errors" in broken.stdout and "got (4,)" in broken.stderr

    (folder / "policy_shapes.py").write_text("ACTION_SHAPE = (8, 4)\n")  # the fix
    fixed = _cli(args, folder)
    assert fixed.returncode == 0, fixed.stdout + fixed.stderr
    assert re.search(r"^0 episodes stored, 4 evaluated \(new run \w+\)$", fixed.stdout, re.M)
    assert ", 0 errors;" in fixed.stdout, fixed.stdout
