"""Which run `inspect` replays, and what it needs to replay one: the run a `--run` text names
(`resolve_run`) and the suite, policy and replan interval the run stored (`replay_setup`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from bench.core.errors import UserError
from bench.policies.protocol import Policy
from bench.policies.specs import (
    identity_needs_policy,
    is_identity_of,
    load_policy,
    policy_identity,
)
from bench.store import Store
from bench.suite import Suite, load_suite

NEWEST = ["updated_at", "run_id"]
"""The order in which the last run is the newest: what `table` takes of a row's runs too."""


def resolve_run(store: Store, run: str | None, echo: Callable[[str], None] | None = None) -> str:
    """The run id for `run`: a run id, a run name or a unique id prefix; the latest-updated run
    when None. A name that several runs share (a rerun after a fix, under the same name) gives
    its newest run, as `table` takes it, and `echo` is told which the others are and how to
    pick one of them instead."""
    runs = store.runs_df()
    if runs.empty:
        raise UserError(f"{store.path}: the store holds no runs; evaluate a policy first")
    if run is None:
        return str(runs.sort_values(NEWEST).iloc[-1]["run_id"])
    if run in set(runs["run_id"]):
        return run
    named = runs[runs["name"] == run].sort_values(NEWEST)
    if len(named) >= 1:
        newest = named.iloc[-1]
        if len(named) > 1 and echo is not None:
            echo(shared_name_note(run, named))
        return str(newest["run_id"])
    prefixed = runs[runs["run_id"].str.startswith(run)]
    if len(prefixed) == 1:
        return str(prefixed.iloc[0]["run_id"])
    if len(prefixed) > 1:
        ids = ", ".join(prefixed["run_id"])
        raise UserError(f"--run {run!r} matches {len(prefixed)} runs ({ids}); pass a run id")
    known = ", ".join(f"{r.name} ({r.run_id})" for r in runs.itertuples())
    raise UserError(f"{store.path}: no run with id or name {run!r} (runs: {known})")


def shared_name_note(name: str, runs: pd.DataFrame) -> str:
    """Which of the runs named `name` (oldest first) is replayed, and the others'."""

    def line(run: Any) -> str:
        commit = run.code_version or "unknown"
        return f"  {run.run_id}  updated {run.updated_at}  commit {commit}  {run.status}"

    rows = list(runs.itertuples())
    others = "\n".join(line(r) for r in rows[:-1])
    return (
        f"note: {len(rows)} runs are named {name!r}; replaying the newest, as `table` shows it:\n"
        f"{line(rows[-1])}\nthe others (pass --run RUN_ID for one of them):\n{others}"
    )


def replay_setup(info: dict[str, Any]) -> tuple[Suite, Policy, int]:
    """The suite, policy and replan interval of a run, checked against what the run stored."""

    where = f"run {info['run_id']} ({info['name']})"
    if not info.get("suite_path"):
        raise UserError(f"{where}: the run stores no suite path, so it cannot be replayed")
    if not Path(info["suite_path"]).is_file():
        raise UserError(
            f"{where}: its suite file {info['suite_path']} is not found from {Path.cwd()} "
            "(a relative path is relative to where the evaluation ran)"
        )
    suite = load_suite(info["suite_path"])
    if suite.raw_hash != info["suite_hash"]:
        raise UserError(
            f"{where}: {info['suite_path']} has changed since the run (suite hash "
            f"{suite.raw_hash}, the run used {info['suite_hash']}); its episodes cannot be replayed"
        )
    config = info["config"]
    replan = config.get("replan")
    if not isinstance(replan, int) or replan < 1:
        raise UserError(f"{where}: config.replan must be a positive integer, got {replan!r}")
    spec = info["policy"]
    # An import spec's identity includes the weights_hash of the object it builds (a policy
    # server's, its metadata), so it is built first; a checkpoint is loaded only once its files
    # are known to be the evaluated ones.
    policy = load_policy(spec, suite) if identity_needs_policy(spec) else None
    if not is_identity_of(config.get("policy"), spec, policy):
        identity = policy_identity(spec, policy)
        raise UserError(
            f"{where}: policy {spec!r} is now {identity}, the run evaluated "
            f"{config['policy']}; its episodes cannot be replayed with it"
        )
    return suite, policy if policy is not None else load_policy(spec, suite), replan
