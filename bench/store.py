"""The results store: one SQLite database in WAL mode at `<results>/store.sqlite`.

Two tables (docs/interfaces.md): `runs` (one row per evaluated configuration on one suite) and
`episodes` (one row per rollout, keyed by run, variant and arm); and since schema version 2 the
host classes each run was trained and evaluated on (`hosts`, `run_hosts`: bench/store_hosts.py).
Writers are rollout workers in several processes at once, any of which may be killed at any
moment, so every write is one short `BEGIN IMMEDIATE` transaction with a busy timeout and
retries, and every insert is an upsert on the primary key: a rerun replaces its earlier row and
never duplicates it. A row is durable once `record_episode` returns (WAL with synchronous=FULL).

Conventions the report relies on:
- `success` is NULL exactly when `error` is set: an error is never a success nor a failure.
- In-domain variants (category `in_domain`) are recorded once, under either arm; perturbed
  variants are recorded under arm `perturbed`, and their clean twins under arm `clean` with the
  same variant id, so the two arms pair up episode by episode.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from bench import store_hosts
from bench.core.errors import UserError
from bench.core.files import atomic_write_json, canonical_json
from bench.core.versions import checkout_version
from bench.core.vocabulary import IN_DOMAIN

if TYPE_CHECKING:
    # pandas is imported by the queries that return frames, not with the module: the CLI's
    # parser imports the store's module and must stay fast.
    import pandas as pd

DB_NAME = "store.sqlite"
SCHEMA_VERSION = 2  # PRAGMA user_version of a store this code writes (2: host classes)
READABLE_VERSIONS = (1, 2)  # read as they are; a write that adds a run upgrades a 1
ARMS = ("perturbed", "clean")
RUN_STATUSES = ("created", "running", "done", "failed", "interrupted")

BUSY_TIMEOUT_S = 10.0  # sqlite waits this long for a lock before raising "database is locked"
WRITE_RETRIES = 8  # further attempts after a lock timeout, with jittered exponential backoff

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    config_json TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    code_version TEXT,
    policy TEXT NOT NULL,
    suite_path TEXT,
    suite_hash TEXT NOT NULL,
    created_at TEXT NOT NULL,
    updated_at TEXT NOT NULL,
    status TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    variant_id TEXT NOT NULL,
    arm TEXT NOT NULL CHECK (arm IN ('perturbed', 'clean')),
    task TEXT NOT NULL,
    category TEXT NOT NULL,
    level INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    success INTEGER CHECK (success IN (0, 1)),
    steps INTEGER,
    wall_s REAL,
    error TEXT,
    created_at TEXT NOT NULL,
    PRIMARY KEY (run_id, variant_id, arm),
    CHECK ((error IS NULL) = (success IS NOT NULL))
) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS runs_by_name ON runs(name);
-- The table's one scan: episodes of every run grouped by (variant, arm, seed) in index order,
-- covering (the primary-key columns, run_id included, are part of every index entry).
CREATE INDEX IF NOT EXISTS episodes_by_variant
    ON episodes(variant_id, arm, seed, task, category, level, success);
"""

_EPISODE_UPSERT = """
INSERT INTO episodes (run_id, variant_id, arm, task, category, level, seed, success, steps,
                      wall_s, error, created_at)
VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
ON CONFLICT (run_id, variant_id, arm) DO UPDATE SET
    task = excluded.task, category = excluded.category, level = excluded.level,
    seed = excluded.seed, success = excluded.success, steps = excluded.steps,
    wall_s = excluded.wall_s, error = excluded.error, created_at = excluded.created_at
"""

T = TypeVar("T")


@dataclass(frozen=True)
class EpisodeRecord:
    """The outcome of one rollout, as stored in `episodes`."""

    variant_id: str
    """Suite variant id, e.g. `PickCube-v1/camera/L3/007`."""
    arm: str
    """`perturbed` (the variant as specified) or `clean` (its clean twin: same task and seed)."""
    task: str
    """ManiSkill task id, e.g. `PickCube-v1`."""
    category: str
    """Perturbation category (`camera`, ..., `layout`) or `in_domain`."""
    level: int
    """Perturbation level (0 for in-domain variants)."""
    seed: int
    """Environment seed of the episode; paired comparisons match on it."""
    success: bool | None
    """Whether the task was solved; None exactly when `error` is set."""
    steps: int
    """Environment steps taken."""
    wall_s: float
    """Wall-clock seconds the episode took."""
    error: str | None = None
    """Why the episode could not be evaluated (exception text), or None."""

    def __post_init__(self) -> None:
        where = f"EpisodeRecord {self.variant_id!r}"
        if self.arm not in ARMS:
            raise ValueError(f"{where}: arm must be one of {ARMS}, got {self.arm!r}")
        if self.error is not None and self.success is not None:
            raise ValueError(f"{where}: success must be None when error is set ({self.error!r})")
        if self.error is None and self.success is None:
            raise ValueError(f"{where}: success must be True or False when there is no error")

    def row(self, run_id: str, created_at: str) -> tuple[Any, ...]:
        """The values of an `episodes` row, in `_EPISODE_UPSERT` order."""
        success = None if self.success is None else int(bool(self.success))
        return (
            run_id,
            self.variant_id,
            self.arm,
            self.task,
            self.category,
            int(self.level),
            int(self.seed),
            success,
            int(self.steps),
            float(self.wall_s),
            self.error,
            created_at,
        )


EPISODE_FIELDS = tuple(f.name for f in fields(EpisodeRecord))


def now_iso() -> str:
    """UTC timestamp with milliseconds, sortable as text."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def run_config_json(config: dict[str, Any]) -> str:
    """The run config as canonical JSON; a UserError when it is not plain JSON data."""
    try:
        return canonical_json(config, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise UserError(
            f"run config must be plain JSON data (dict/list/str/number): {err}"
        ) from err


def config_hash(config: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a run config."""
    return hashlib.sha256(run_config_json(config).encode()).hexdigest()


def make_run_id(cfg_hash: str, suite_hash: str) -> str:
    """Deterministic run id: the same config on the same suite is always the same run."""
    return hashlib.sha256(f"{cfg_hash}:{suite_hash}".encode()).hexdigest()[:16]


def _is_lock_error(err: sqlite3.OperationalError) -> bool:
    msg = str(err).lower()
    return "locked" in msg or "busy" in msg


class Store:
    """Handle on `<results_dir>/store.sqlite`; creates the directory and the schema if needed.

    One connection per process and thread is opened lazily, so a Store may be passed to forked
    workers or threads. Set `create=False` to require an existing store (for readers).
    """

    def __init__(self, results_dir: str | os.PathLike[str], create: bool = True) -> None:
        self.results_dir = Path(results_dir)
        self.path = self.results_dir / DB_NAME
        if not create and not self.path.is_file():
            raise UserError(
                f"no results store at {self.path}: run an evaluation first "
                "(`perturbation-suite run ...`) or pass --results DIR of an existing one"
            )
        if self.results_dir.exists() and not self.results_dir.is_dir():
            raise UserError(f"results path {self.results_dir} exists and is not a directory")
        self.results_dir.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._init_schema()

    # -- connections and transactions ---------------------------------------------------------

    def _conn(self) -> sqlite3.Connection:
        """This process's and thread's connection (reopened after a fork)."""
        conn = getattr(self._local, "conn", None)
        if conn is None or getattr(self._local, "pid", None) != os.getpid():
            conn = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
            conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA foreign_keys = ON")
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    def close(self) -> None:
        """Closes this thread's connection (a later call reopens one)."""
        conn = getattr(self._local, "conn", None)
        if conn is not None and self._local.pid == os.getpid():
            conn.close()
        self._local.conn = None

    def _with_retry(self, fn: Callable[[sqlite3.Connection], T]) -> T:
        """Runs fn in one BEGIN IMMEDIATE transaction, retrying while another writer holds it."""
        for attempt in range(WRITE_RETRIES + 1):
            conn = self._conn()
            try:
                conn.execute("BEGIN IMMEDIATE")
                try:
                    result = fn(conn)
                    conn.execute("COMMIT")
                    return result
                except BaseException:
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                    raise
            except sqlite3.OperationalError as err:
                if not _is_lock_error(err) or attempt == WRITE_RETRIES:
                    raise
                time.sleep(min(2.0, 0.05 * 2**attempt) * (0.5 + random.random()))
        raise AssertionError("unreachable")

    def _init_schema(self) -> None:
        try:
            self._set_wal()
            # Only a new store needs the write lock that creating tables takes; an older one is
            # read as it is and upgraded by the first write that needs it (`ensure_run`), so a
            # reader never changes a published file.
            version = self._conn().execute("PRAGMA user_version").fetchone()[0]
            if version not in READABLE_VERSIONS:
                self._with_retry(self._create_tables)
        except sqlite3.DatabaseError as err:
            raise UserError(f"{self.path} is not a readable results store: {err}") from err

    def _set_wal(self) -> None:
        conn = self._conn()
        for attempt in range(WRITE_RETRIES + 1):
            try:
                # WAL is a property of the file: set once, then every connection uses it.
                if conn.execute("PRAGMA journal_mode").fetchone()[0].lower() != "wal":
                    conn.execute("PRAGMA journal_mode = WAL")
                break
            except sqlite3.OperationalError as err:
                if not _is_lock_error(err) or attempt == WRITE_RETRIES:
                    raise
                time.sleep(0.05 * (attempt + 1))

    def _create_tables(self, conn: sqlite3.Connection) -> None:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise UserError(
                f"{self.path}: store schema version {version} is newer than this code's "
                f"({SCHEMA_VERSION}); update arps-bench to read it"
            )
        if version == SCHEMA_VERSION:
            return
        # One statement at a time: executescript would commit the surrounding transaction.
        for statement in filter(str.strip, _SCHEMA.split(";")):
            conn.execute(statement)
        store_hosts.create(conn, now_iso())  # a version-1 store's runs become `unknown`
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    # -- runs ---------------------------------------------------------------------------------

    def ensure_run(
        self,
        name: str,
        config: dict[str, Any],
        policy: str,
        suite_path: str | os.PathLike[str] | None,
        suite_hash: str,
        code_version: str | None = None,
        hosts: dict[str, store_hosts.HostSpec] | None = None,
    ) -> str:
        """Creates the run of (config, suite) or finds it again; returns its run_id.

        The run id depends only on the config hash and the suite hash. Finding an existing run
        refreshes its name, policy and updated_at; its status and episodes are kept. `hosts`
        (`{"train": ..., "eval": ...}`, bench/store_hosts.py) adds the host classes this
        sitting trained and evaluates on; a class the run already has is not added twice.
        """
        if not name:
            raise UserError("run name must be a non-empty string")
        if not suite_hash:
            raise UserError(f"run {name!r}: suite_hash must be a non-empty string")
        cfg_json = run_config_json(config)
        cfg_hash = hashlib.sha256(cfg_json.encode()).hexdigest()
        run_id = make_run_id(cfg_hash, suite_hash)
        version = code_version if code_version is not None else checkout_version()
        stamp = now_iso()
        row = (
            run_id,
            name,
            cfg_json,
            cfg_hash,
            version,
            policy,
            None if suite_path is None else str(suite_path),
            suite_hash,
            stamp,
            stamp,
            "created",
        )

        def upsert(c: sqlite3.Connection) -> None:
            self._create_tables(c)  # a version-1 store is upgraded by its first new run
            c.execute(
                "INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                "ON CONFLICT (run_id) DO UPDATE SET name = excluded.name, "
                "policy = excluded.policy, updated_at = excluded.updated_at",
                row,
            )
            store_hosts.record(c, run_id, hosts or {}, stamp)

        self._with_retry(upsert)
        return run_id

    def set_status(self, run_id: str, status: str) -> None:
        """Sets a run's status (one of RUN_STATUSES)."""
        if status not in RUN_STATUSES:
            raise UserError(f"run status must be one of {RUN_STATUSES}, got {status!r}")

        def update(c: sqlite3.Connection) -> None:
            cur = c.execute(
                "UPDATE runs SET status = ?, updated_at = ? WHERE run_id = ?",
                (status, now_iso(), run_id),
            )
            if cur.rowcount == 0:
                raise UserError(f"{self.path}: no run with run_id {run_id!r}")

        self._with_retry(update)

    def run_info(self, run_id: str) -> dict[str, Any]:
        """The `runs` row of run_id as a dict (config_json parsed into `config`)."""
        cur = self._conn().execute("SELECT * FROM runs WHERE run_id = ?", (run_id,))
        row = cur.fetchone()
        if row is None:
            raise UserError(f"{self.path}: no run with run_id {run_id!r}")
        info = dict(zip([d[0] for d in cur.description], row, strict=True))
        info["config"] = json.loads(info["config_json"])
        roles, classes = store_hosts.read(self._conn())
        info["hosts"] = {
            role: [classes.get(h, h) for h in store_hosts.role_hosts(roles, run_id, role)]
            for role in store_hosts.ROLES
        }
        return info

    def run_hosts(self) -> tuple[dict[str, dict[str, list[str]]], dict[str, Any]]:
        """(run_id -> role -> host ids, host id -> class) of every run (bench/store_hosts.py)."""
        return store_hosts.read(self._conn())

    # -- episodes -----------------------------------------------------------------------------

    def record_episode(self, run_id: str, record: EpisodeRecord) -> None:
        """Stores one episode durably (replacing an earlier row of the same variant and arm)."""
        self.record_episodes(run_id, [record])

    def record_episodes(self, run_id: str, records: Iterable[EpisodeRecord]) -> int:
        """Stores many episodes in one transaction; returns how many."""
        stamp = now_iso()
        # Key order makes the inserts sequential in the primary-key B-tree (3x faster in bulk);
        # the sort is stable, so of two records with one key the later still wins.
        rows = sorted((r.row(run_id, stamp) for r in records), key=lambda row: (row[1], row[2]))
        if not rows:
            return 0

        def insert(c: sqlite3.Connection) -> None:
            try:
                c.executemany(_EPISODE_UPSERT, rows)
            except sqlite3.IntegrityError as err:
                if "FOREIGN KEY" in str(err):
                    raise UserError(
                        f"{self.path}: no run with run_id {run_id!r}; call ensure_run first"
                    ) from err
                raise

        self._with_retry(insert)
        return len(rows)

    def recorded_keys(self, run_id: str, include_errors: bool = True) -> set[tuple[str, str]]:
        """(variant_id, arm) of every stored episode of the run, to skip them on resume.

        With include_errors=False, episodes that ended in an error are left out so that a resume
        evaluates them again.
        """
        sql = "SELECT variant_id, arm FROM episodes WHERE run_id = ?"
        if not include_errors:
            sql += " AND error IS NULL"
        return {(v, a) for v, a in self._conn().execute(sql, (run_id,))}

    # -- queries ------------------------------------------------------------------------------

    def query_df(
        self, sql: str, params: Iterable[Any] = (), selected_runs: list[str] | None = None
    ) -> pd.DataFrame:
        """Runs a read-only query and returns its result as a DataFrame.

        With `selected_runs`, the query can join `temp.selected_runs(run_id, idx)`: those run ids
        with their positions in the list (a per-connection table, so threads do not collide).
        """
        import pandas as pd

        conn = self._conn()
        if selected_runs is not None:
            conn.execute(
                "CREATE TEMP TABLE IF NOT EXISTS selected_runs "
                "(run_id TEXT PRIMARY KEY, idx INTEGER NOT NULL) WITHOUT ROWID"
            )
            conn.execute("DELETE FROM temp.selected_runs")
            conn.executemany(
                "INSERT INTO temp.selected_runs VALUES (?, ?)",
                [(run_id, i) for i, run_id in enumerate(selected_runs)],
            )
        return pd.read_sql_query(sql, conn, params=tuple(params))

    def runs_df(self) -> pd.DataFrame:
        """Every run, oldest first."""
        return self.query_df("SELECT * FROM runs ORDER BY created_at, run_id")

    def episodes_df(self, run_ids: Iterable[str] | None = None) -> pd.DataFrame:
        """Episodes of the given runs (all runs when None); `success` is a nullable boolean."""
        sql, params = "SELECT * FROM episodes", []
        if run_ids is not None:
            params = list(run_ids)
            sql += f" WHERE run_id IN ({','.join('?' * len(params))})" if params else " WHERE 0"
        df = self.query_df(sql + " ORDER BY run_id, variant_id, arm", params)
        df["success"] = df["success"].astype("boolean")
        return df

    def count_episodes(self) -> int:
        """Number of stored episodes over all runs."""
        return int(self._conn().execute("SELECT COUNT(*) FROM episodes").fetchone()[0])

    def integrity_check(self) -> str:
        """`PRAGMA integrity_check` result: "ok" for a sound database file."""
        return "; ".join(r[0] for r in self._conn().execute("PRAGMA integrity_check"))


def _rate_block(episodes: pd.DataFrame) -> dict[str, Any]:
    """Counts, success rate (over episodes without error) and its 95 % Wilson interval."""
    from bench.core.stats import wilson_interval

    n_episodes = len(episodes)
    n_errors = int(episodes["error"].notna().sum())
    n_success = int(episodes["success"].sum())  # NA (errors) are skipped
    n_valid = n_episodes - n_errors
    lo, hi = wilson_interval(n_success, n_valid)
    success_rate = n_success / n_valid if n_valid else None
    return {
        "n_episodes": n_episodes,
        "n_success": n_success,
        "n_errors": n_errors,
        "success_rate": success_rate,
        "pc_success": None if success_rate is None else 100 * success_rate,
        "ci95": None if not n_valid else [float(lo), float(hi)],
    }


def eval_info(store: Store, run_id: str) -> dict[str, Any]:
    """LeRobot-style evaluation summary of one run (see write_eval_info)."""
    import pandas as pd

    info = store.run_info(run_id)
    eps = store.episodes_df([run_id])
    per_episode = [
        {
            "variant_id": r.variant_id,
            "arm": r.arm,
            "task": r.task,
            "category": r.category,
            "level": int(r.level),
            "seed": int(r.seed),
            "success": None if pd.isna(r.success) else bool(r.success),
            "steps": None if pd.isna(r.steps) else int(r.steps),
            "wall_s": None if pd.isna(r.wall_s) else float(r.wall_s),
            "error": None if pd.isna(r.error) else str(r.error),
        }
        for r in eps.itertuples(index=False)
    ]
    per_task = [
        {"task": task, "arm": arm, **_rate_block(g)}
        for (task, arm), g in eps.groupby(["task", "arm"], sort=True)
    ]
    per_group = [
        {"group": category, "arm": arm, **_rate_block(g)}
        for (category, arm), g in eps.groupby(["category", "arm"], sort=True)
    ] + [
        {"group": f"{category}/L{level}", "arm": arm, **_rate_block(g)}
        for (category, level, arm), g in eps.groupby(["category", "level", "arm"], sort=True)
    ]
    in_domain = eps["category"] == IN_DOMAIN
    overall = {
        "all": _rate_block(eps),
        "in_domain": _rate_block(eps[in_domain]),
        "perturbed": _rate_block(eps[~in_domain & (eps["arm"] == "perturbed")]),
        "clean": _rate_block(eps[~in_domain & (eps["arm"] == "clean")]),
    }
    run = {k: v for k, v in info.items() if k != "config_json"}  # `config` holds it parsed
    return {
        "run": run,
        "per_episode": per_episode,
        "per_task": per_task,
        "per_group": per_group,
        "overall": overall,
    }


def write_eval_info(store: Store, run_id: str, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Writes a LeRobot-style `eval_info.json` for one run and returns its content.

    Keys: `run` (the runs row), `per_episode` (every episode), `per_task` (per task and arm),
    `per_group` (per category and arm, and per `category/L<level>` and arm) and `overall` (`all`,
    `in_domain`, `perturbed`, `clean`). Every rate carries n_success, n_episodes, n_errors,
    success_rate (over episodes without error; null when there is none), pc_success and `ci95`,
    the 95 % Wilson interval of success_rate.
    """
    content = eval_info(store, run_id)
    path = atomic_write_json(path, content, indent=2, allow_nan=False)
    return content


__all__ = [
    "ARMS",
    "DB_NAME",
    "EPISODE_FIELDS",
    "EpisodeRecord",
    "RUN_STATUSES",
    "Store",
    "eval_info",
    "write_eval_info",
    "config_hash",
    "make_run_id",
]
