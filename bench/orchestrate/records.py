"""One writer of the results store: evaluations on other nodes send their records to the driver.

The results store is SQLite in WAL mode, which needs every process that opens it to be on one
host (SQLite does not support WAL over a network filesystem). With the Ray executor an evaluation
runs on any node, so it does not open the store: its `TaskRecorder` sends each run and episode
as a `record` event, through the executor's event queue, to the driver (the `run` process), whose
`DriverRecords` writes it with a `StoreRecorder`. An episode is acknowledged once the driver has
written it; a record still in the queue when the driver dies is lost with the queue, and the
resumed evaluation runs that episode again. What a resumed evaluation may skip is read by the
driver before the task starts (`stored_episodes`) and handed to it.

The local executor's workers run on the driver's host and write the store themselves (the
simplest, fastest path): no recorder is installed there, and `results_recorder` returns a
StoreRecorder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.evaluation.recorder import EpisodeKey, Recorder, StoreRecorder, run_id_of
from bench.store import DB_NAME, EpisodeRecord, Store

RECORD = "record"  # event kind of a store write sent by a task
Event = tuple[str, str, Any]
Stored = dict[str, list[tuple[str, str, bool]]]
"""run_id -> (variant_id, arm, ended in an error) of each episode already in the store."""

_TASK_RECORDER: TaskRecorder | None = None  # set while a Ray task runs an evaluation job


@dataclasses.dataclass
class TaskRecorder:
    """A Recorder inside a task on any node: sends every write to the driver, opens no file."""

    key: str
    """The eval job's key (the events name their job)."""
    stored: Stored
    """What the store held for this job's runs when the task was submitted."""
    send: Callable[[Event], None]
    """Puts an event on the driver's queue and returns once the queue holds it."""

    def start_run(
        self, name: str, config: dict[str, Any], policy: str, suite_path: str | None,
        suite_hash: str, include_errors: bool = True, hosts: dict[str, Any] | None = None,
    ) -> tuple[str, set[EpisodeKey]]:  # fmt: skip
        from bench.core.versions import checkout_version

        run_id = run_id_of(config, suite_hash)  # the driver checks that it finds the same
        args = {"name": name, "config": config, "policy": policy, "suite_path": suite_path,
                "suite_hash": suite_hash, "code_version": checkout_version(),
                "hosts": hosts}  # fmt: skip: the task's node's classes, not the driver's
        self.send((RECORD, self.key, ("start_run", run_id, args)))
        stored = self.stored.get(run_id, ())
        done = {(v, a) for v, a, error in stored if include_errors or not error}
        return run_id, done

    def record(self, run_id: str, records: list[EpisodeRecord]) -> None:
        rows = [dataclasses.asdict(r) for r in records]
        self.send((RECORD, self.key, ("episodes", run_id, rows)))

    def finish(self, run_id: str, status: str) -> None:
        self.send((RECORD, self.key, ("finish", run_id, status)))


@contextlib.contextmanager
def recording_to_driver(recorder: TaskRecorder) -> Iterator[None]:
    """Makes `results_recorder` return `recorder` while a task runs its job."""
    global _TASK_RECORDER
    previous, _TASK_RECORDER = _TASK_RECORDER, recorder
    try:
        yield
    finally:
        _TASK_RECORDER = previous


def results_recorder(results_dir: str | os.PathLike[str]) -> Recorder:
    """The recorder an evaluation job writes through: the driver's in a Ray task, else the store
    of `results_dir` itself."""
    return _TASK_RECORDER if _TASK_RECORDER is not None else StoreRecorder(results_dir)


def stored_episodes(results_dir: str | os.PathLike[str], job_key: str) -> Stored:
    """The episodes of every run that eval job `job_key` wrote (every evaluation stores its job
    key in its run config), for a task to skip on resume."""
    if not (Path(results_dir) / DB_NAME).is_file():
        return {}
    store = Store(results_dir, create=False)
    try:
        rows = store.query_df(
            "SELECT e.run_id, e.variant_id, e.arm, e.error IS NOT NULL AS failed FROM episodes e "
            "JOIN runs r ON r.run_id = e.run_id WHERE json_extract(r.config_json, '$.job') = ?",
            (job_key,),
        )
    finally:
        store.close()
    out: Stored = {}
    for row in rows.itertuples(index=False):
        out.setdefault(row.run_id, []).append((row.variant_id, row.arm, bool(row.failed)))
    return out


class DriverRecords:
    """The driver's side: applies the `record` events of tasks to the results store."""

    def __init__(self) -> None:
        self._recorders: dict[str, StoreRecorder] = {}

    def _recorder(self, results_dir: str) -> StoreRecorder:
        if results_dir not in self._recorders:
            self._recorders[results_dir] = StoreRecorder(results_dir)
        return self._recorders[results_dir]

    def apply(self, results_dir: str, message: tuple[Any, ...]) -> None:
        """Writes one task message (`start_run`, `episodes` or `finish`) durably; raises
        UserError on a message this code does not know or a run id that does not match."""
        op, run_id, payload = message
        recorder = self._recorder(results_dir)
        if op == "start_run":
            expected = run_id_of(payload["config"], payload["suite_hash"])
            if expected != run_id:  # checked before writing: the task hashes differently
                raise UserError(
                    f"evaluation run id mismatch: the task computed {run_id}, the store "
                    f"{expected} (different arps-bench versions on the nodes?)"
                )
            recorder.start_run(**payload)
        elif op == "episodes":
            recorder.record(run_id, [EpisodeRecord(**row) for row in payload])
        elif op == "finish":
            recorder.finish(run_id, payload)
        else:
            raise UserError(f"unknown record message {op!r} from an evaluation task")

    def close(self) -> None:
        for recorder in self._recorders.values():
            recorder.close()
        self._recorders.clear()
