"""What the policy-spec tests (import specs, websocket specs) share: the eval command line and the
check that a malformed spec exits 2 with one line naming it, before anything is written."""

from __future__ import annotations

from pathlib import Path

from bench.cli import main
from bench.store import DB_NAME


def eval_args(policy: str, results: Path) -> list[str]:
    return ["eval", "suites/quick.yaml", "--policy", policy, "--category", "in_domain",
            "--task", "PushCube-v1", "--results", str(results)]  # fmt: skip


def assert_spec_refused(spec: str, problem: str, results: Path, capsys) -> None:
    """`eval --policy spec` exits 2, its one error line names the spec and `problem`, and the
    results directory holds no store."""
    assert main(eval_args(spec, results)) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: policy {spec!r}: ") and problem in err, err
    assert err.count("\n") == 1 and not (results / DB_NAME).exists()
