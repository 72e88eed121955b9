"""`perturbation-suite runs`: the runs of a results store, as a table and as JSON."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from synthetic_store import fill_seeds, rate_string

from bench.cli import main
from bench.store import Store

REPO = Path(__file__).resolve().parents[1]


def test_runs_lists_row_seed_status_episodes_and_success(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = Store(tmp_path)
    ids = fill_seeds(store, {
        "default": ("default", {0: {("A", "in_domain", 0, "perturbed"): rate_string(3, 4),
                                    ("A", "light", 2, "perturbed"): "10E0",
                                    ("A", "light", 2, "clean"): "1111"}}),
        "oracle": ("reference", {None: {("A", "in_domain", 0, "perturbed"): "11"}}),
    })  # fmt: skip
    store.close()
    assert main(["runs", "--results", str(tmp_path), "--json"]) == 0
    runs = {r["row"]: r for r in json.loads(capsys.readouterr().out)}
    default = runs["default"]
    assert default["seed"] == 0 and default["run_id"] == ids["default", 0]
    assert (default["status"], default["commit"]) == ("done", "commit-a")
    assert (default["episodes"], default["errors"]) == (12, 1)
    assert default["in_domain"] == 0.75 and default["total"] == pytest.approx(1 / 3, abs=1e-4)
    assert runs["oracle"]["seed"] is None and runs["oracle"]["total"] is None
    assert main(["runs", "--results", str(tmp_path)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].split()[:3] == ["row", "seed", "run"] and len(text) == 3
    assert text[1].split()[:2] == ["default", "0"] and "75.0" in text[1] and "33.3" in text[1]


def test_runs_of_the_published_embedded_default(capsys: pytest.CaptureFixture[str]) -> None:
    folder = REPO / "results" / "embedded-default"
    before = (folder / "store.sqlite").read_bytes()
    assert main(["runs", "--results", str(folder), "--json"]) == 0
    runs = json.loads(capsys.readouterr().out)
    assert len(runs) == 19 and all(r["row"] and "seed" in r for r in runs)
    seeds = Counter((r["row"], r["seed"]) for r in runs)
    trained = {(row, seed) for row in ("default", "conv_bc", "blind") for seed in range(6)}
    assert set(seeds) == trained | {("oracle", None)} and max(seeds.values()) == 1
    assert (folder / "store.sqlite").read_bytes() == before  # listing leaves the copy as is


def test_runs_without_a_store_names_what_it_expected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["runs", "--results", str(tmp_path / "none")]) == 2
    assert "no results store" in capsys.readouterr().err
