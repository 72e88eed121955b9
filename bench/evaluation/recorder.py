"""Where an evaluation's runs and episodes go: the results store, directly or through a writer.

`evaluate` talks to a `Recorder`: it opens (or finds) its run, records each finished episode and
closes the run. `StoreRecorder` writes the store itself; it is what a local evaluation uses, and
what the orchestrator's driver uses on behalf of evaluations that run on other machines (SQLite
in WAL mode must only be opened by processes on one host), which send it their records instead
(bench.orchestrate.records).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Protocol

from bench.store import EpisodeRecord, Store, config_hash, make_run_id, write_eval_info

EpisodeKey = tuple[str, str]  # (variant_id, arm)


def run_id_of(config: dict[str, Any], suite_hash: str) -> str:
    """The run id `Store.ensure_run` gives (config, suite): computable without the store."""
    return make_run_id(config_hash(config), suite_hash)


class Recorder(Protocol):
    """What an evaluation needs from the results store."""

    def start_run(
        self, name: str, config: dict[str, Any], policy: str, suite_path: str | None,
        suite_hash: str, include_errors: bool = True, hosts: dict[str, Any] | None = None,
    ) -> tuple[str, set[EpisodeKey]]:  # fmt: skip
        """Creates the run of (config, suite) or finds it again and marks it running; returns its
        id and the episodes already recorded (those that ended in an error only with
        `include_errors`), which a resumed evaluation skips. `hosts` adds where the policy was
        trained and where this sitting evaluates (bench/store_hosts.py)."""
        ...

    def record(self, run_id: str, records: list[EpisodeRecord]) -> None:
        """Stores finished episodes (an upsert: a rerun of one replaces it, never duplicates)."""
        ...

    def finish(self, run_id: str, status: str) -> None:
        """Sets the run's final status; `done` also writes its `eval_info.json`."""
        ...


class StoreRecorder:
    """A Recorder that writes `<results_dir>/store.sqlite` from this process."""

    def __init__(self, results_dir: str | os.PathLike[str]) -> None:
        self.results_dir = Path(results_dir)
        self.store = Store(self.results_dir)

    def start_run(
        self, name: str, config: dict[str, Any], policy: str, suite_path: str | None,
        suite_hash: str, include_errors: bool = True, code_version: str | None = None,
        hosts: dict[str, Any] | None = None,
    ) -> tuple[str, set[EpisodeKey]]:  # fmt: skip
        run_id = self.store.ensure_run(name, config, policy, suite_path, suite_hash, code_version,
                                       hosts)  # fmt: skip
        self.store.set_status(run_id, "running")
        return run_id, self.store.recorded_keys(run_id, include_errors=include_errors)

    def record(self, run_id: str, records: list[EpisodeRecord]) -> None:
        self.store.record_episodes(run_id, records)

    def finish(self, run_id: str, status: str) -> None:
        self.store.set_status(run_id, status)
        if status == "done":
            name = self.store.run_info(run_id)["name"]
            out = self.results_dir / "eval" / f"{name}-{run_id}"
            out.mkdir(parents=True, exist_ok=True)
            write_eval_info(self.store, run_id, out / "eval_info.json")

    def close(self) -> None:
        self.store.close()
