"""Every command stops quietly when the reader of its output goes away (`... | head -1`): no
BrokenPipeError traceback, no "Exception ignored" line from the interpreter's last flush, and the
exit status a shell reports for a tool that SIGPIPE stopped (141).

Each command runs as a child process whose stdout is a pipe with its read end already closed,
so its first write fails, whether Python buffers stdout (a pipe, by default) or not
(PYTHONUNBUFFERED); one more runs through a real `| head -1`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_report import OUTCOMES, fill

from bench.cli import EXIT_CLOSED_PIPE
from bench.store import Store

ROOT = Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "suites" / "quick.yaml")


def closed_reader(argv: list[str], cwd: Path, unbuffered: bool) -> subprocess.CompletedProcess:
    """`perturbation-suite ARGV` writing into a pipe nobody reads any more."""
    read, write = os.pipe()
    os.close(read)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if unbuffered:
        env["PYTHONUNBUFFERED"] = "1"
    try:
        return subprocess.run(
            [sys.executable, "-m", "bench.cli", *argv], cwd=cwd, env=env, stdout=write,
            stderr=subprocess.PIPE, text=True, timeout=300,
        )  # fmt: skip
    finally:
        os.close(write)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("pipes") / "results"
    store = Store(path)
    fill(store, OUTCOMES)
    store.close()
    return path


@pytest.mark.parametrize("unbuffered", [False, True], ids=["buffered", "unbuffered"])
@pytest.mark.parametrize(
    "argv",
    [
        ["list", QUICK],
        ["describe", QUICK],
        ["show", QUICK, "PickCube-v1/camera/L3/000"],
        ["runs", "--results", "{results}", "--json"],
        ["runs", "--results", "{results}"],
        ["--help"],
        ["eval", "--help"],
    ],
    ids=lambda argv: " ".join(argv[:2]) if isinstance(argv, list) else None,
)
def test_a_closed_pipe_ends_the_command_quietly(
    argv: list[str], unbuffered: bool, results: Path, tmp_path: Path
) -> None:
    argv = [arg.format(results=results) for arg in argv]
    done = closed_reader(argv, tmp_path, unbuffered)
    assert done.stderr == "", done.stderr
    assert done.returncode == EXIT_CLOSED_PIPE


def test_table_into_a_closed_pipe_still_writes_its_files(results: Path, tmp_path: Path) -> None:
    """The table is written before its summary is printed: a closed pipe loses only the print."""
    done = closed_reader(["table", "--results", str(results), "--out", str(tmp_path)],
                         tmp_path, unbuffered=False)  # fmt: skip
    assert done.stderr == "" and done.returncode == EXIT_CLOSED_PIPE
    assert (tmp_path / "ablation_table.md").stat().st_size > 0


def test_list_into_head(tmp_path: Path) -> None:
    """As a user types it: far more output than a pipe holds, `head` reading one line."""
    suite = ROOT / "suites" / "maniskill_plus_8.yaml"
    command = f"set -o pipefail; {sys.executable} -m bench.cli list {suite} | head -1"
    done = subprocess.run(["bash", "-c", command], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.stdout.count("\n") == 1 and "/in_domain/" in done.stdout
    assert done.stderr == "", done.stderr
    assert done.returncode == EXIT_CLOSED_PIPE


def test_a_broken_pipe_that_is_not_stdout_is_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    """A socket or a child's pipe breaking inside a command is an error to report, not the
    reader of our output going away: it propagates (with its traceback)."""
    import bench.cli

    def breaks(args: object) -> int:
        raise BrokenPipeError(32, "a policy server's socket")

    parser = bench.cli.build_parser()
    monkeypatch.setattr(bench.cli, "build_parser", lambda: parser)
    parser.set_defaults(func=breaks)
    monkeypatch.setattr(bench.cli, "stdout_closed", lambda: False)
    with pytest.raises(BrokenPipeError, match="socket"):
        bench.cli.main([])
