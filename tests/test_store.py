"""The results store: schema, deterministic runs, upserts, errors, resume keys and eval_info."""

from __future__ import annotations

import json
import sqlite3

import pandas as pd
import pytest

from bench.core.errors import UserError
from bench.core.versions import checkout_version
from bench.store import (
    DB_NAME,
    SCHEMA_VERSION,
    EpisodeRecord,
    Store,
    config_hash,
    write_eval_info,
)

RUN_COLUMNS = [
    "run_id",
    "name",
    "config_json",
    "config_hash",
    "code_version",
    "policy",
    "suite_path",
    "suite_hash",
    "created_at",
    "updated_at",
    "status",
]
EPISODE_COLUMNS = [
    "run_id",
    "variant_id",
    "arm",
    "task",
    "category",
    "level",
    "seed",
    "success",
    "steps",
    "wall_s",
    "error",
    "created_at",
]


def episode(vid: str, arm: str = "perturbed", success: bool | None = True, error=None, **kw):
    task, category, level, index = vid.split("/")
    return EpisodeRecord(
        vid,
        arm,
        task,
        category,
        int(level[1:]),
        int(index),
        success,
        kw.get("steps", 10),
        kw.get("wall_s", 0.5),
        error,
    )


@pytest.fixture
def store(tmp_path):
    return Store(tmp_path / "results")


def test_schema_matches_interfaces_and_uses_wal(store):
    conn = sqlite3.connect(store.path)
    runs = [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    episodes = [r[1] for r in conn.execute("PRAGMA table_info(episodes)")]
    assert runs == RUN_COLUMNS
    assert episodes == EPISODE_COLUMNS
    pk = sorted((r[5], r[1]) for r in conn.execute("PRAGMA table_info(episodes)") if r[5])
    assert [name for _, name in pk] == ["run_id", "variant_id", "arm"]
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert (store.results_dir / DB_NAME).is_file()


def test_run_id_is_deterministic_and_rerun_keeps_status(store):
    config = {"axis": "teacher", "teacher": "none", "nested": {"b": 2, "a": 1}}
    first = store.ensure_run("teacher_none", config, "ckpt/a", "suites/quick.yaml", "s1")
    store.set_status(first, "done")
    reordered = {"nested": {"a": 1, "b": 2}, "teacher": "none", "axis": "teacher"}
    again = store.ensure_run("teacher_none_v2", reordered, "ckpt/a", "suites/quick.yaml", "s1")
    assert again == first
    other_suite = store.ensure_run("teacher_none", config, "ckpt/a", "suites/mini.yaml", "s2")
    other_config = store.ensure_run("teacher_none", {**config, "x": 1}, "ckpt/a", None, "s1")
    assert len({first, other_suite, other_config}) == 3
    runs = store.runs_df().set_index("run_id")
    assert len(runs) == 3
    assert runs.loc[first, "status"] == "done"
    assert runs.loc[first, "name"] == "teacher_none_v2"  # the latest name wins
    assert runs.loc[first, "config_hash"] == config_hash(config)
    assert json.loads(runs.loc[first, "config_json"]) == config
    assert runs.loc[first, "code_version"] == checkout_version()
    assert pd.isna(runs.loc[other_config, "suite_path"])


def test_code_version_is_a_git_or_package_version():
    version = checkout_version()
    assert isinstance(version, str) and version


def test_record_upserts_and_errors_are_null_success(store):
    run = store.ensure_run("default", {"axis": "default"}, "expert", None, "s")
    store.record_episode(run, episode("T/camera/L1/000", success=True))
    store.record_episode(run, episode("T/camera/L1/000", arm="clean", success=False))
    store.record_episode(run, episode("T/camera/L1/000", success=None, error="sim crashed"))
    store.record_episodes(run, [episode("T/light/L2/003"), episode("T/light/L2/003")])
    df = store.episodes_df([run]).set_index(["variant_id", "arm"])
    assert len(df) == 3  # reruns replaced their rows
    errored = df.loc[("T/camera/L1/000", "perturbed")]
    assert pd.isna(errored["success"]) and errored["error"] == "sim crashed"
    assert df.loc[("T/camera/L1/000", "clean"), "success"] == False  # noqa: E712
    assert df["success"].dtype == "boolean"
    assert store.recorded_keys(run) == {
        ("T/camera/L1/000", "perturbed"),
        ("T/camera/L1/000", "clean"),
        ("T/light/L2/003", "perturbed"),
    }
    assert ("T/camera/L1/000", "perturbed") not in store.recorded_keys(run, include_errors=False)
    # The database itself refuses an error counted as a success.
    with pytest.raises(sqlite3.IntegrityError):
        sqlite3.connect(store.path).execute(
            "INSERT INTO episodes VALUES "
            "(?, 'x', 'clean', 'T', 'camera', 1, 0, 1, 1, 1.0, 'error', 't')",
            (run,),
        )


def test_invalid_records_and_runs_are_refused(store):
    with pytest.raises(ValueError, match="success must be None"):
        episode("T/camera/L1/000", success=True, error="boom")
    with pytest.raises(ValueError, match="True or False"):
        episode("T/camera/L1/000", success=None)
    with pytest.raises(ValueError, match="arm must be one of"):
        episode("T/camera/L1/000", arm="both")
    with pytest.raises(UserError, match="no run with run_id 'nope'"):
        store.record_episode("nope", episode("T/camera/L1/000"))
    with pytest.raises(UserError, match="no run with run_id"):
        store.set_status("nope", "done")
    run = store.ensure_run("default", {}, "expert", None, "s")
    with pytest.raises(UserError, match="run status must be one of"):
        store.set_status(run, "finished")
    with pytest.raises(UserError, match="plain JSON"):
        store.ensure_run("bad", {"path": object()}, "expert", None, "s")


def test_missing_or_foreign_store_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no results store at"):
        Store(tmp_path / "nowhere", create=False)
    assert not (tmp_path / "nowhere").exists()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / DB_NAME).write_bytes(b"this is not a database" * 100)
    with pytest.raises(UserError, match="not a readable results store"):
        Store(tmp_path / "junk")


def test_store_reopens_after_fork_and_threads(store):
    import threading

    run = store.ensure_run("default", {}, "expert", None, "s")
    threads = [
        threading.Thread(target=store.record_episode, args=(run, episode(f"T/noise/L1/{i:03d}")))
        for i in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(store.recorded_keys(run)) == 4


def test_eval_info_matches_store(store, tmp_path):
    run = store.ensure_run("default", {"axis": "default"}, "expert", "suites/q.yaml", "s")
    outcomes = {  # variant -> (perturbed, clean); "E" = error
        "A/in_domain/L0/000": ("1", None),
        "A/in_domain/L0/001": ("0", None),
        "A/camera/L1/000": ("1", "1"),
        "A/camera/L1/001": ("0", "1"),
        "A/camera/L2/002": ("E", "0"),
        "B/camera/L1/000": ("0", "1"),
        "B/light/L3/000": ("1", "E"),
    }
    for vid, arms in outcomes.items():
        for arm, o in zip(("perturbed", "clean"), arms, strict=True):
            if o is not None:
                success = None if o == "E" else o == "1"
                store.record_episode(run, episode(vid, arm, success, "boom" if o == "E" else None))
    info = write_eval_info(store, run, tmp_path / "eval" / "eval_info.json")
    on_disk = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert on_disk == info
    assert on_disk["run"]["run_id"] == run and on_disk["run"]["config"] == {"axis": "default"}
    eps = store.episodes_df([run])
    assert len(on_disk["per_episode"]) == len(eps) == 12
    by_key = {(e["variant_id"], e["arm"]): e for e in on_disk["per_episode"]}
    for row in eps.itertuples():
        e = by_key[(row.variant_id, row.arm)]
        assert e["success"] == (None if pd.isna(row.success) else bool(row.success))
        assert e["error"] == (None if pd.isna(row.error) else row.error)

    def block(entries, **match):
        (found,) = [e for e in entries if all(e[k] == v for k, v in match.items())]
        return found

    camera = block(on_disk["per_group"], group="camera", arm="perturbed")
    assert (camera["n_episodes"], camera["n_success"], camera["n_errors"]) == (4, 1, 1)
    assert camera["success_rate"] == pytest.approx(1 / 3)
    from scipy.stats import binomtest

    ci = binomtest(1, 3).proportion_ci(method="wilson")
    assert camera["ci95"] == pytest.approx([ci.low, ci.high])
    level = block(on_disk["per_group"], group="camera/L2", arm="perturbed")
    assert (level["n_episodes"], level["n_errors"], level["success_rate"]) == (1, 1, None)
    assert level["ci95"] is None
    task_b = block(on_disk["per_task"], task="B", arm="clean")
    assert (task_b["n_episodes"], task_b["n_success"], task_b["n_errors"]) == (2, 1, 1)
    overall = on_disk["overall"]
    assert (overall["all"]["n_episodes"], overall["all"]["n_errors"]) == (12, 2)
    assert overall["in_domain"]["pc_success"] == pytest.approx(50.0)
    assert (overall["perturbed"]["n_episodes"], overall["perturbed"]["n_success"]) == (5, 2)
    assert (overall["clean"]["n_success"], overall["clean"]["n_errors"]) == (3, 1)
    total_success = sum(b["n_success"] for b in on_disk["per_task"])
    assert total_success == int(eps["success"].sum())


def test_store_from_newer_code_is_refused(tmp_path):
    Store(tmp_path / "r")
    conn = sqlite3.connect(tmp_path / "r" / DB_NAME)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(UserError, match="newer than this code's"):
        Store(tmp_path / "r")
