"""The one-writer path of the Ray executor without Ray: a task's TaskRecorder sends its run and
episodes as events, the driver's DriverRecords writes them to a real store, and the episodes it
finds for the job are what a resumed task skips."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.core.errors import UserError
from bench.orchestrate.records import RECORD, DriverRecords, TaskRecorder, stored_episodes
from bench.store import EpisodeRecord, Store

CONFIG = {"axis": "reference", "row": "oracle", "job": "0123456789abcdef"}


def episode(i: int, error: str | None = None) -> EpisodeRecord:
    success = None if error else bool(i % 2)
    return EpisodeRecord(f"PickCube-v1/in_domain/L0/{i:03d}", "perturbed", "PickCube-v1",
                         "in_domain", 0, i, success, 10, 0.1, error)  # fmt: skip


def apply_all(events: list, results: Path) -> None:
    driver = DriverRecords()
    try:
        for kind, key, message in events:
            assert kind == RECORD and key == CONFIG["job"]
            driver.apply(str(results), message)
    finally:
        driver.close()


def test_a_task_s_records_reach_the_store_through_the_driver_and_a_resume_skips_them(
    tmp_path: Path,
) -> None:
    results = tmp_path / "results"
    events: list = []
    task = TaskRecorder(CONFIG["job"], stored_episodes(results, CONFIG["job"]), events.append)
    run_id, done = task.start_run("oracle", CONFIG, "expert", "suites/quick.yaml", "h")
    assert done == set() and not results.exists()  # the task opened nothing
    task.record(run_id, [episode(0), episode(1, error="RuntimeError: boom")])
    task.record(run_id, [episode(2)])
    apply_all(events, results)

    store = Store(results, create=False)
    assert store.run_info(run_id)["status"] == "running"
    assert store.count_episodes() == 3
    stored = stored_episodes(results, CONFIG["job"])
    assert sorted(stored) == [run_id]
    resumed = TaskRecorder(CONFIG["job"], stored, [].append)
    _, done = resumed.start_run("oracle", CONFIG, "expert", "suites/quick.yaml", "h")
    assert done == {(episode(i).variant_id, "perturbed") for i in range(3)}
    _, retry = resumed.start_run("oracle", CONFIG, "expert", "suites/quick.yaml", "h",
                                 include_errors=False)  # fmt: skip
    assert retry == {(episode(i).variant_id, "perturbed") for i in (0, 2)}

    events.clear()
    task.record(run_id, [episode(1)])  # a retried task's rerun of an episode replaces it
    task.finish(run_id, "done")
    apply_all(events, results)
    assert store.count_episodes() == 3
    assert store.run_info(run_id)["status"] == "done"
    assert (results / "eval" / f"oracle-{run_id}" / "eval_info.json").is_file()
    assert stored_episodes(results, "another job") == {}


def test_the_driver_refuses_a_run_id_it_does_not_compute_and_unknown_messages(
    tmp_path: Path,
) -> None:
    driver = DriverRecords()
    args = {"name": "oracle", "config": CONFIG, "policy": "expert", "suite_path": None,
            "suite_hash": "h", "code_version": "test"}  # fmt: skip
    with pytest.raises(UserError, match="run id mismatch"):
        driver.apply(str(tmp_path), ("start_run", "not-the-run-id", args))
    assert Store(tmp_path).runs_df().empty  # refused before anything was written
    with pytest.raises(UserError, match="unknown record message 'delete'"):
        driver.apply(str(tmp_path), ("delete", "x", None))
    driver.close()
