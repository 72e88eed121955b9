"""Every long-running subcommand takes the same `--no-progress` flag (bench.commands'
`add_progress_option`), and it does what it says: no progress bar on stderr."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from bench.cli import build_parser, main
from bench.commands.run import _NotATerminal
from bench.orchestrate.scheduler import JobView

ROOT = Path(__file__).resolve().parents[1]

# Each long-running subcommand with its required arguments (values are never opened here).
LONG_RUNNING: dict[str, list[str]] = {
    "eval": ["eval", "s.yaml", "--policy", "random"],
    "collect": ["collect", "s.yaml", "--episodes", "1", "--out", "d"],
    "experts": ["experts", "s.yaml"],
    "train": ["train", "--data", "d", "--out", "o"],
    "teacher-train": ["teacher-train", "jepa-mini", "--data", "d"],
    "cache": ["cache", "--teacher", "jepa-mini", "--data", "d"],
    "diagnose": ["diagnose", "--teachers", "jepa-mini", "--data", "d"],
    "run": ["run", "grid.yaml"],
    "inspect": ["inspect", "-o", "o"],
    "sensitivity": ["sensitivity", "ckpt", "--data", "d"],
    "analyze": ["analyze", "--policies", "p", "--data", "d", "--suite", "s.yaml"],
}


@pytest.mark.parametrize("command", sorted(LONG_RUNNING))
def test_every_long_running_command_accepts_no_progress(command: str) -> None:
    parser = build_parser()
    argv = LONG_RUNNING[command]
    assert parser.parse_args(argv).no_progress is False
    assert parser.parse_args([*argv, "--no-progress"]).no_progress is True


def test_eval_no_progress_draws_no_bar(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    argv = ["eval", "suites/quick.yaml", "--policy", "random", "--category", "in_domain",
            "--task", "PushCube-v1", "--results", str(tmp_path)]  # fmt: skip
    assert main([*argv, "--no-progress"]) == 0
    quiet = capsys.readouterr()
    assert "successes, 0 errors" in quiet.out and "ep/s" not in quiet.err, quiet.err
    assert "eval:" not in quiet.err
    assert main(argv) == 0  # the same run again: nothing left to do, nothing loaded, no bar
    again = capsys.readouterr()
    assert "4 episodes stored, 0 evaluated (resumed run" in again.out, again.out
    assert "eval:" not in again.err, again.err


def test_run_no_progress_gives_the_plain_job_view() -> None:
    """On a terminal the grid's job view redraws in place; with --no-progress it sees no
    terminal and prints one plain line per job state change."""

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    terminal = Terminal()
    assert JobView(None, terminal).live  # type: ignore[arg-type]
    assert not JobView(None, _NotATerminal(terminal)).live  # type: ignore[arg-type]
    _NotATerminal(terminal).write("line\n")
    assert terminal.getvalue() == "line\n"
