"""`perturbation-suite publish`: a grid's store copied fit to commit, with its provenance, and
the same table read back from the copy."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from synthetic_store import fill_seeds, rate_string

from bench.cli import main as cli_main
from bench.core.errors import UserError
from bench.orchestrate.scheduler import portable
from bench.report.output import make_table
from bench.report.publish import publish
from bench.store import Store

CELLS = {
    ("A", "in_domain", 0, "perturbed"): None,
    ("A", "light", 2, "perturbed"): None,
    ("A", "light", 2, "clean"): None,
}


def cells(k_in: int, k_light: int, k_clean: int, n: int = 10) -> dict:
    keys = list(CELLS)
    return {keys[0]: rate_string(k_in, n), keys[1]: rate_string(k_light, n),
            keys[2]: rate_string(k_clean, n)}  # fmt: skip


def grid_results(tmp_path: Path) -> Path:
    """A grid's results folder as a machine elsewhere left it: absolute paths, a WAL store, a
    manifest with one evaluation not finished, one ledger record."""
    results = tmp_path / "machine" / "results"
    suite = tmp_path / "machine" / "checkout" / "suites" / "two.yaml"
    store = Store(results)
    ids = fill_seeds(store, {
        "default": ("default", {0: cells(8, 3, 9), 1: cells(6, 2, 8)}),
        "blind": ("reference", {0: cells(1, 1, 1)}),
    }, suite_path=suite)  # fmt: skip
    checkpoint = tmp_path / "machine" / "runs" / "train" / "default_s0-0123"
    con = sqlite3.connect(results / "store.sqlite")
    con.execute("UPDATE runs SET policy = ? WHERE run_id = ?", (str(checkpoint), ids["default", 0]))
    con.execute(
        "UPDATE runs SET policy = 'ws://10.0.0.2:8000' WHERE run_id = ?", (ids["blind", 0],)
    )
    con.commit()
    con.close()
    rows = [
        {"name": "default", "seed": 0, "state": "done", "run_id": ids["default", 0]},
        {"name": "default", "seed": 1, "state": "cached", "run_id": ids["default", 1]},
        {"name": "blind", "seed": 0, "state": "done", "run_id": ids["blind", 0]},
        {"name": "blind", "seed": 1, "state": "interrupted", "run_id": None},
    ]
    manifest = {
        "grid": str(suite.parent / "ablations" / "g.yaml"),
        "profile": "mini",
        "suite": str(suite),
        "written_at": "2026-12-17T10:00:00",
        "rows": rows,
    }
    (results / "grid.json").write_text(json.dumps(manifest))
    (results / "jobs").mkdir()
    (results / "jobs" / "k1.json").write_text(json.dumps({
        "label": "eval default s0", "kind": "eval", "started_at": 1797500000.0,
        "finished_at": 1797500125.0, "wall_s": 125.0, "output": str(results),
    }))  # fmt: skip
    return results


def test_publish_copies_episodes_and_says_where_they_came_from(tmp_path: Path) -> None:
    results = grid_results(tmp_path)
    out = tmp_path / "repo" / "results" / "mini"
    published = publish(results, out, command="perturbation-suite run g.yaml", note="Partial.")
    assert (published.runs, published.episodes) == (3, 90)
    assert (published.evaluations_done, published.evaluations_planned) == (3, 4)
    assert sorted(p.name for p in out.iterdir()) == [
        "PROVENANCE.md",
        "grid.json",
        "provenance.json",
        "store.sqlite",
    ]  # fmt: skip: one store file, no -wal or -shm beside it
    con = sqlite3.connect(out / "store.sqlite")
    paths = dict(
        con.execute(
            "SELECT name || seed_of, suite_path FROM (SELECT name, suite_path, "
            "json_extract(config_json, '$.seed') AS seed_of FROM runs)"
        )
    )
    policies = {p for (p,) in con.execute("SELECT policy FROM runs")}
    assert con.execute("PRAGMA journal_mode").fetchone() == ("wal",)  # as the store opens it
    con.close()
    assert set(paths.values()) == {"suites/two.yaml"}
    assert policies == {"runs/train/default_s0-0123", "expert", "ws://10.0.0.2:8000"}
    for name in ("grid.json", "provenance.json", "PROVENANCE.md"):
        assert str(tmp_path) not in (out / name).read_text(), name
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["command"] == "perturbation-suite run g.yaml" and prov["profile"] == "mini"
    assert prov["grid"] == "suites/ablations/g.yaml"
    by_run = {(r["name"], r["seed"]): r["episodes"] for r in prov["runs"]}
    assert by_run["default", 0]["in_domain"] == {"valid": 10, "successes": 8}
    assert by_run["default", 1]["clean"] == {"valid": 10, "successes": 8}
    assert prov["jobs"] == [{"label": "eval default s0", "kind": "eval", "wall_s": 125.0,
                             "started": "2026-12-17T09:33:20+00:00",
                             "finished": "2026-12-17T09:35:25+00:00"}]  # fmt: skip
    page = (out / "PROVENANCE.md").read_text()
    assert "| default | 0 | commit-a | done | 10 (8) | 10 (3) | 10 (9) | 0 |" in page
    assert "- blind seed 1: interrupted" in page and "Partial." in page
    assert "2 min 05 s" in page


def test_the_published_folder_gives_the_same_table(tmp_path: Path) -> None:
    results = grid_results(tmp_path)
    out = tmp_path / "published"
    publish(results, out)
    make_table(results, tmp_path / "from_source")
    assert cli_main(["table", "--results", str(out)]) == 0
    source = (tmp_path / "from_source" / "ablation_table.md").read_text()
    assert (out / "ablation_table.md").read_text() == source
    snapshot = (out / "store.sqlite").read_bytes()
    assert cli_main(["table", "--results", str(out)]) == 0
    assert (out / "store.sqlite").read_bytes() == snapshot  # reading leaves a committed copy as is
    assert not list(out.glob("store.sqlite-*"))  # no write-ahead log or shared memory left
    assert "default" in source and "blind" in source


def test_a_snapshot_ignores_a_writer_s_uncommitted_episodes(tmp_path: Path) -> None:
    results = grid_results(tmp_path)
    writer = sqlite3.connect(results / "store.sqlite")
    writer.execute("BEGIN IMMEDIATE")
    writer.execute("DELETE FROM episodes")  # not committed: a grid mid-transaction
    try:
        published = publish(results, tmp_path / "out")
    finally:
        writer.rollback()
        writer.close()
    assert published.episodes == 90


def test_bad_inputs_name_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no results store to publish"):
        publish(tmp_path / "nothing", tmp_path / "out")
    results = grid_results(tmp_path)
    with pytest.raises(UserError, match="expected a folder other than --results"):
        publish(results, results)
    (results / "grid.json").write_text(json.dumps({"rows": "all"}))
    with pytest.raises(UserError, match=r"grid\.json: field 'rows': expected a list"):
        publish(results, tmp_path / "out")
    (results / "grid.json").unlink()
    with pytest.raises(UserError, match="no grid manifest"):
        publish(results, tmp_path / "out")


def test_portable_paths() -> None:
    assert portable("/m/x/suites/ablations/g.yaml") == "suites/ablations/g.yaml"
    assert portable("/m/w/runs/train/a-1") == "runs/train/a-1"
    assert portable("/elsewhere/model.ckpt") == "model.ckpt"
    assert portable(None) is None
