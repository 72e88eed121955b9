"""Files are written with the user's umask, as `open()` would create them: 0644 under umask 022.

Every atomic write goes through `bench.core.files.atomic_path`, whose temporary file comes from
`tempfile.mkstemp` (mode 0600, which the rename would keep). One file of each writer is checked
here: the table's files and figures, a run's eval_info.json, a job record, the grid manifest, a
teacher cache's arrays, a checkpoint of `train` (whose safetensors files `save_file` would leave
0600) and a mini teacher's weights; the rerun recordings are checked in test_inspect.py. A last
test keeps every other module off mkstemp and NamedTemporaryFile, so that no writer bypasses the
helper.
"""

from __future__ import annotations

import io
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_orchestration_fakes import FakeBackend, write_grid
from test_report import OUTCOMES, fill

from bench.cli import main
from bench.core.files import atomic_write, atomic_write_text, current_umask, default_file_mode
from bench.orchestrate.scheduler import RunArgs, run
from bench.store import Store, write_eval_info

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def umask_022() -> Iterator[None]:
    """The usual umask for the test, the process's own restored after it."""
    previous = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(previous)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_the_umask_is_read_without_changing_it() -> None:
    previous = os.umask(0o027)
    try:
        assert current_umask() == 0o027 and default_file_mode() == 0o640
        assert current_umask() == 0o027  # reading it left it as it was
    finally:
        os.umask(previous)


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077, 0o002])
def test_an_atomic_write_has_the_mode_open_gives(umask: int, tmp_path: Path) -> None:
    previous = os.umask(umask)
    try:
        with open(tmp_path / "by_open.txt", "w") as f:
            f.write("x")
        atomic_write_text(tmp_path / "atomic.txt", "x")
        atomic_write(tmp_path / "atomic.bin", lambda f: f.write(b"x"))
    finally:
        os.umask(previous)
    expected = mode(tmp_path / "by_open.txt")
    assert expected == 0o666 & ~umask
    assert mode(tmp_path / "atomic.txt") == mode(tmp_path / "atomic.bin") == expected


def test_table_files_and_figures_are_0644(umask_022: None, tmp_path: Path, capsys) -> None:
    results = tmp_path / "results"
    fill(Store(results), OUTCOMES)
    assert main(["table", "--results", str(results)]) == 0
    capsys.readouterr()
    written = [
        *(results / f"ablation_table.{ext}" for ext in ("md", "csv", "tex")),
        results / "ablation_seeds.csv",
        *sorted(results.glob("ablation_*.png")),
    ]
    assert len(written) >= 7 and all(p.is_file() for p in written)
    assert {p.name: oct(mode(p)) for p in written} == {p.name: "0o644" for p in written}


def test_eval_info_is_0644(umask_022: None, tmp_path: Path) -> None:
    store = Store(tmp_path / "results")
    run_id = fill(store, {"default": OUTCOMES["default"]})["default"]
    path = tmp_path / "eval" / "eval_info.json"
    write_eval_info(store, run_id, path)
    assert mode(path) == 0o644


def test_job_records_and_the_grid_manifest_are_0644(umask_022: None, tmp_path: Path) -> None:
    grid = write_grid(tmp_path)
    backend = FakeBackend(log=str(tmp_path / "exec.log"))
    args = RunArgs(grid=grid, results=tmp_path / "results", work=tmp_path / "runs")
    assert run(args, backend=backend, out=io.StringIO()).exit_code == 0
    records = sorted((tmp_path / "runs").rglob("*.json"))
    assert records, "the grid run wrote no job record"
    assert {oct(mode(p)) for p in records} == {"0o644"}
    assert mode(tmp_path / "results" / "grid.json") == 0o644


def test_numpy_arrays_written_through_atomic_write_are_0644(umask_022: None, tmp_path) -> None:
    # The teacher cache writes its fields this way (bench/teachers/cache.py).
    path = atomic_write(tmp_path / "field.npy", lambda f: np.save(f, np.zeros(3)))
    assert mode(path) == 0o644 and np.load(path).shape == (3,)


def test_train_writes_its_checkpoint_0644(umask_022: None, tmp_path: Path, capsys) -> None:
    """`train --out` as typed: the weights, the train state (safetensors, which sets 0600 itself),
    a snapshot, the config, the metrics and the DONE record."""
    from synthetic import write_synthetic_dataset
    from test_train import TINY

    data = write_synthetic_dataset(tmp_path / "data")
    sets = {**TINY, "steps": 2, "snapshot_every": 2}
    argv = ["train", "--data", str(data), "--out", str(tmp_path / "ck"), "--no-progress"]
    assert main(argv + [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]) == 0
    capsys.readouterr()
    written = sorted(p for p in (tmp_path / "ck").rglob("*") if p.is_file())
    names = {p.relative_to(tmp_path / "ck").as_posix() for p in written}
    assert {"model.safetensors", "train_state.safetensors", "config.json", "metrics.jsonl",
            "DONE", "snapshots/step_000002/model.safetensors"} <= names  # fmt: skip
    assert {p.name: oct(mode(p)) for p in written} == {p.name: "0o644" for p in written}


def test_a_mini_teacher_is_saved_0644(umask_022: None, tmp_path: Path) -> None:
    from synthetic_episodes import write_dataset
    from test_teachers import TINY

    from bench.teachers import train_teacher
    from bench.teachers.training import with_overrides

    data = write_dataset(tmp_path / "data", episodes_per_task=1, steps=40)
    args = with_overrides("quick", **{**TINY, "steps": 1})
    train_teacher("dino-mini", data, out=tmp_path / "teacher", args=args, progress=False)
    for name in ("model.safetensors", "config.json"):
        assert mode(tmp_path / "teacher" / name) == 0o644, name


def test_no_module_creates_temporary_files_around_the_helper() -> None:
    pattern = re.compile(r"\b(mkstemp|NamedTemporaryFile)\b")
    offenders = [
        str(path.relative_to(REPO))
        for root in ("bench", "models")
        for path in sorted((REPO / root).rglob("*.py"))
        if path != REPO / "bench" / "core" / "files.py" and pattern.search(path.read_text())
    ]
    assert offenders == [], f"write through bench.core.files.atomic_path instead: {offenders}"
