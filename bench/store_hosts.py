"""Where each run of the results store was trained and evaluated: its host classes.

Schema version 2 of the store (bench/store.py) adds two tables:

- `hosts (host_id, class_json)`: each host class once (bench.core.host: CPU, kernel-selecting
  instruction set, numeric mode, threads, torch/MKL/oneDNN versions);
- `run_hosts (run_id, role, host_id, first_at)`: the classes a run's policy was trained on
  (`role` train) and its episodes evaluated on (`role` eval). A run evaluated in two sittings on
  two classes has two eval rows: it is mixed, and says so.

`host_id` is a class's id, or `unknown` (recorded before hosts were: every run a version-1 store
held when it was upgraded, and a checkpoint that records no host) or `untrained` (the training
host of the scripted expert and the random policy). A version-1 store is read as it is (its runs
are all unknown) and upgraded only by the first write that adds a run, so reading a published
store never changes its file.
"""

from __future__ import annotations

import json
import sqlite3
from typing import Any

from bench.core.host import UNKNOWN, UNTRAINED, host_label

ROLES = ("train", "eval")
SCHEMA = """
CREATE TABLE IF NOT EXISTS hosts (
    host_id TEXT PRIMARY KEY,
    class_json TEXT NOT NULL
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS run_hosts (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    role TEXT NOT NULL CHECK (role IN ('train', 'eval')),
    host_id TEXT NOT NULL,
    first_at TEXT NOT NULL,
    PRIMARY KEY (run_id, role, host_id)
) WITHOUT ROWID
"""
HostSpec = dict[str, Any] | str | list[Any] | None
"""A role's host: a class (bench.core.host.host_class), `unknown`, `untrained`, a list of them
(a checkpoint trained in sittings on several classes), or None (not recorded at all)."""


def create(conn: sqlite3.Connection, stamp: str) -> None:
    """Creates the host tables; every run already in the store gets `unknown` for both roles
    (its episodes came from a host nobody recorded)."""
    for statement in filter(str.strip, SCHEMA.split(";")):
        conn.execute(statement)
    for role in ROLES:
        conn.execute(
            "INSERT OR IGNORE INTO run_hosts SELECT run_id, ?, ?, ? FROM runs",
            (role, UNKNOWN, stamp),
        )


def record(conn: sqlite3.Connection, run_id: str, hosts: dict[str, HostSpec], stamp: str) -> None:
    """Adds the run's host of each role in `hosts` (a class is stored once in `hosts`)."""
    for role, given in hosts.items():
        if role not in ROLES:
            raise ValueError(f"host role must be one of {ROLES}, got {role!r}")
        for spec in given if isinstance(given, list) else [given]:
            _record_one(conn, run_id, role, spec, stamp)


def _record_one(conn: sqlite3.Connection, run_id: str, role: str, spec: Any, stamp: str) -> None:
    if spec is None:
        return
    if isinstance(spec, dict):
        host_id = str(spec["id"])
        conn.execute(
            "INSERT OR IGNORE INTO hosts VALUES (?, ?)", (host_id, json.dumps(spec, sort_keys=True))
        )
    else:
        host_id = str(spec)
    conn.execute(
        "INSERT OR IGNORE INTO run_hosts VALUES (?, ?, ?, ?)", (run_id, role, host_id, stamp)
    )


def has_tables(conn: sqlite3.Connection) -> bool:
    row = conn.execute(
        "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name IN ('hosts', 'run_hosts')"
    ).fetchone()
    return row[0] == 2


def read(conn: sqlite3.Connection) -> tuple[dict[str, dict[str, list[str]]], dict[str, Any]]:
    """(run_id -> role -> host ids in the order first recorded, host id -> class) of a store;
    both empty for a version-1 store, whose runs are then all unknown."""
    if not has_tables(conn):
        return {}, {}
    roles: dict[str, dict[str, list[str]]] = {}
    rows = conn.execute("SELECT run_id, role, host_id FROM run_hosts ORDER BY first_at, host_id")
    for run_id, role, host_id in rows:
        roles.setdefault(run_id, {}).setdefault(role, []).append(host_id)
    classes = {h: json.loads(c) for h, c in conn.execute("SELECT host_id, class_json FROM hosts")}
    return roles, classes


def role_hosts(roles: dict[str, dict[str, list[str]]], run_id: str, role: str) -> list[str]:
    """The host ids of a run's role; `[unknown]` where none is recorded. A run recorded as
    unknown and later as a class is mixed; its known ids are kept beside `unknown`."""
    return roles.get(run_id, {}).get(role) or [UNKNOWN]


def summary(ids: list[str], classes: dict[str, Any]) -> str:
    """A role's hosts in words: a class's label with its id, `unknown`, `untrained` (`-`), or
    `mixed: a; b` for several."""
    words = [_word(h, classes) for h in ids]
    return words[0] if len(words) == 1 else "mixed: " + "; ".join(words)


def _word(host_id: str, classes: dict[str, Any]) -> str:
    if host_id == UNTRAINED:
        return "-"
    if host_id in classes:
        return f"{host_label(classes[host_id])} [{host_id}]"
    return UNKNOWN


def single(ids: list[str]) -> str | None:
    """The one known class id of a role, or None (unknown, untrained or mixed)."""
    if len(ids) == 1 and ids[0] not in (UNKNOWN, UNTRAINED):
        return ids[0]
    return None
