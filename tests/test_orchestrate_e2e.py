"""End to end: the real ARPS grid at the quick profile (collection, offline teachers, caches,
every training and evaluation), then a rerun that finds everything cached. Slow: tens of minutes
on two cores (`pytest -m slow tests/test_orchestrate_e2e.py`)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.orchestrate.grid import load_grid
from bench.store import Store

REPO = Path(__file__).resolve().parents[1]
GRID = REPO / "suites" / "ablations" / "arps.yaml"


def _cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "bench.cli", "run", str(GRID), "--profile", "quick", "--suite",
           str(REPO / "suites" / "quick.yaml"), *args]  # fmt: skip
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)


@pytest.mark.slow
def test_quick_grid_end_to_end(tmp_path: Path) -> None:
    dirs = ("--results", str(tmp_path / "results"), "--work", str(tmp_path / "runs"))
    start = time.time()
    first = _cli(*dirs)
    wall = time.time() - start
    print(f"quick grid: {wall / 60:.1f} min wall")
    assert first.returncode == 0, first.stdout[-4000:] + first.stderr[-4000:]
    assert "next: perturbation-suite table" in first.stdout

    rows = load_grid(GRID).selected_rows("quick")
    manifest = json.loads((tmp_path / "results" / "grid.json").read_text())
    assert sorted(r["name"] for r in manifest["rows"]) == sorted(r.name for r in rows)
    assert {r["state"] for r in manifest["rows"]} == {"done"}
    runs = Store(tmp_path / "results", create=False).runs_df().set_index("run_id")
    for entry in manifest["rows"]:
        run = runs.loc[entry["run_id"]]
        assert run["status"] == "done" and run["name"] == entry["name"]
        assert json.loads(run["config_json"])["axis"] == entry["axis"]

    again = _cli("--dry-run", *dirs)
    assert again.returncode == 0
    assert "to run" not in again.stdout.splitlines()[0], again.stdout


@pytest.mark.slow
def test_oracle_row_runs_the_real_evaluation_and_resumes_from_the_store(tmp_path: Path) -> None:
    """The scripted expert needs no training: a real evaluation through the harness runners."""
    dirs = ("--results", str(tmp_path / "results"), "--work", str(tmp_path / "runs"))
    first = _cli("--only", "oracle", *dirs)
    assert first.returncode == 0, first.stdout[-4000:] + first.stderr[-4000:]
    store = Store(tmp_path / "results", create=False)
    (run_id,) = store.runs_df()["run_id"]
    assert store.run_info(run_id)["status"] == "done" and store.count_episodes() > 0
    again = _cli("--only", "oracle", "--dry-run", *dirs)
    assert "1 cached" in again.stdout and f"run {run_id}" in again.stdout
