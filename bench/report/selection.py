"""Which runs of the store make the ablation table: one suite, rows by name, one run per seed.

A row of the table is a configuration: every run of the suite with that name (the grid names an
evaluation after its row). A run's training seed is `seed` in its stored config (the grid writes
it into every evaluation's config, and `eval --policy CKPT` copies it from the checkpoint's
config.json; an untrained reference has none). A row therefore holds one run per training
seed.

Rule for reruns: of several runs of one row with the same seed (a retrain, another commit, a
changed config), the most recently updated run is used and every other one is listed in a note
(its id, commit and seed) and in `Selection.superseded`; nothing is dropped without a word.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from bench.core.errors import UserError
from bench.report.reference import ROW_ORDER, published_row_name
from bench.report.table_model import DEFAULT_ROW
from bench.store import Store

AXIS_ORDER = (
    "default",
    "teacher",
    "state_capacity",
    "extraction_layer",
    "future_target",
    "state_loss",
    "gradient",
    "objective",
    "interface",
)
TRAILING_AXES = ("baseline", "reference")  # Fast-WAM and the scripted expert close the table
RUN_COLUMNS = ["run_id", "name", "axis", "seed", "policy", "config_hash", "code_version", "status"]


@dataclass
class Selection:
    """The runs one table is built from."""

    runs: pd.DataFrame
    """One row per run used, grouped by table row in display order, seeds ascending inside a row
    (no seed first): RUN_COLUMNS, suite_hash, suite_path, and `teacher` and `report_row` as the
    run's config records them (a grid's evaluations do; None where it does not)."""
    rows: pd.DataFrame
    """One row per table row (configuration) in display order: name, axis, n_runs, seeds (text,
    `-` for a run without a seed) and run_ids (text, in the order of `seeds`)."""
    superseded: pd.DataFrame
    """Runs left out because a newer run has their row and seed: run_id, name, seed,
    code_version, updated_at, superseded_by."""
    suite_hash: str
    """The suite every run was evaluated on."""
    suite_name: str | None
    """The suite's `name` (read from its file when it is still there, else the file's stem), or
    None when the store has no path for it."""
    notes: list[str] = field(default_factory=list)
    """What the reader must know about the selection (other suites, superseded runs, partial
    runs)."""


def training_seed(config_json: str | None) -> int | str | None:
    """The training seed recorded in a run's config (`seed`), or None (untrained, unrecorded)."""
    seed = json.loads(config_json).get("seed") if config_json else None
    if seed is None or isinstance(seed, int):
        return seed
    return str(seed)


def config_value(config_json: str | None, name: str) -> Any:
    """A field of a run's stored config, or None."""
    return json.loads(config_json).get(name) if config_json else None


def seed_text(seed: Any) -> str:
    """`seed 3`, or `no seed` for a run without a training seed."""
    return "no seed" if no_seed(seed) else f"seed {seed}"


def no_seed(seed: Any) -> bool:
    """Whether a run has no training seed (None, or NaN after a round trip through pandas)."""
    return seed is None or (isinstance(seed, float) and seed != seed)


def seed_sort_key(seed: Any) -> tuple:
    """Runs without a seed first, then seeds in natural order (integers before text)."""
    if no_seed(seed):
        return (0, 0, "")
    return (1, 0, seed) if isinstance(seed, int) else (1, 1, str(seed))


def _axis_of(name: str, config_json: str) -> str:
    return row_axis(name, json.loads(config_json) if config_json else {})


def row_axis(name: str, config: dict) -> str:
    """The grid axis of row `name` from its run's config (`default` for the default row,
    `other` where the config names none): the first part of `row_sort_key`."""
    if name == DEFAULT_ROW:
        return "default"
    axis = config.get("axis")
    return str(axis) if axis else "other"


def _natural_key(text: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


def row_sort_key(axis: str, name: str) -> tuple:
    """Report axis order, unknown axes sorted after them, baseline and reference last; inside an
    axis the report's row order, then natural order of the names."""
    if axis in AXIS_ORDER:
        axis_rank: tuple = (0, AXIS_ORDER.index(axis), "")
    elif axis in TRAILING_AXES:
        axis_rank = (2, TRAILING_AXES.index(axis), "")
    else:
        axis_rank = (1, 0, axis)
    key = published_row_name(name)
    published_rank = ROW_ORDER.index(key) if key in ROW_ORDER else len(ROW_ORDER)
    return (*axis_rank, published_rank, _natural_key(name))


def _choose_suite(store: Store, runs: pd.DataFrame, suite_hash: str | None) -> str:
    """The suite hash to tabulate: the given one (or its unique prefix), else the suite of the
    most recently updated run."""
    if suite_hash is None:
        return str(runs.sort_values("updated_at")["suite_hash"].iloc[-1])
    matching = sorted({h for h in runs["suite_hash"] if str(h).startswith(suite_hash)})
    if len(matching) != 1:
        found = ", ".join(sorted(set(runs["suite_hash"])))
        raise UserError(
            f"{store.path}: --suite-hash {suite_hash!r} matches {len(matching)} suites; "
            f"expected exactly one of: {found}"
        )
    return matching[0]


def suite_name(suite_path: Any) -> str | None:
    """The suite's name: `name` of its YAML file when it can still be read (the store records the
    path at evaluation time), else the file's stem; None without a path."""
    if no_seed(suite_path) or not str(suite_path):
        return None
    path = Path(str(suite_path))
    try:
        name = yaml.safe_load(path.read_text()).get("name")
    except (OSError, yaml.YAMLError, AttributeError):
        name = None
    return str(name) if name else path.stem


def _superseded(runs: pd.DataFrame) -> pd.DataFrame:
    """Every run that a more recently updated run of the same row and seed replaces."""
    ordered = runs.sort_values("updated_at")
    newest = ordered.groupby(["name", "seed_key"], sort=False)["run_id"].transform("last")
    old = ordered[ordered["run_id"] != newest].copy()
    old["superseded_by"] = newest[old.index]
    keep = ["run_id", "name", "seed", "code_version", "updated_at", "superseded_by"]
    return old[keep].reset_index(drop=True)


def _superseded_note(row: pd.Series, runs: pd.DataFrame) -> str:
    newer = runs.set_index("run_id").loc[row["superseded_by"]]
    return (
        f"run {row['run_id']} of row {row['name']!r} ({seed_text(row['seed'])}, commit "
        f"{row['code_version'] or 'unknown'}) superseded by run {row['superseded_by']} (commit "
        f"{newer['code_version'] or 'unknown'}): the newest run of each row and seed is used"
    )


def _status_note(run: pd.Series) -> str:
    seed = "" if no_seed(run["seed"]) else f" seed {run['seed']}"
    return f"run {run['name']!r}{seed} ({run['run_id']}) has status {run['status']!r}: partial"


def _only_seeds(
    store: Store, runs: pd.DataFrame, seeds: tuple[int, ...]
) -> tuple[pd.DataFrame, str | None]:
    """The runs of the given training seeds, and of none (untrained references), and a note
    of how many runs of other seeds were left out (None when none was)."""
    keep = runs["seed"].map(lambda s: no_seed(s) or s in seeds)
    text = ", ".join(map(str, seeds))
    if not (keep & ~runs["seed"].map(no_seed)).any():
        found = sorted({s for s in runs["seed"] if not no_seed(s)}, key=seed_sort_key)
        raise UserError(
            f"{store.path}: --seeds {text}: no run of these training seeds (the store has seeds "
            f"{', '.join(map(str, found)) or 'none'})"
        )
    left = int((~keep).sum())
    note = f"training seeds {text} only (--seeds): {left} run(s) of other seeds left out"
    return runs[keep].copy(), note if left else None


def _rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One line per table row (runs already in display order)."""
    grouped = runs.groupby("name", sort=False)
    return pd.DataFrame(
        {
            "axis": grouped["axis"].first(),
            "n_runs": grouped.size(),
            "seeds": grouped["seed"].agg(
                lambda s: ", ".join("-" if no_seed(v) else str(v) for v in s)
            ),  # fmt: skip
            "run_ids": grouped["run_id"].agg(", ".join),
        }
    ).reset_index()


def select_runs(
    store: Store, suite_hash: str | None = None, seeds: tuple[int, ...] | None = None
) -> Selection:
    """The runs of one suite, one per (row name, training seed), in display order; see the module
    docstring for the rule. Without `suite_hash` the suite of the most recently updated run.
    With `seeds`, only runs of those training seeds and runs without a seed (the untrained
    references) are kept: the table of one seed set, e.g. for a replication."""
    runs = store.runs_df()
    if runs.empty:
        raise UserError(f"{store.path}: the results store holds no runs yet; evaluate some first")
    chosen = _choose_suite(store, runs, suite_hash)
    notes: list[str] = []
    others = runs[runs["suite_hash"] != chosen]
    if len(others):
        notes.append(
            f"{len(others)} run(s) on other suites left out (suite hashes: "
            f"{', '.join(sorted(set(others['suite_hash'])))}); choose one with --suite-hash"
        )
    runs = runs[runs["suite_hash"] == chosen].copy()
    runs["seed"] = pd.Series([training_seed(c) for c in runs["config_json"]], index=runs.index,
                             dtype=object)  # fmt: skip
    runs["seed_key"] = [repr(seed_sort_key(s)) for s in runs["seed"]]
    for name in ("teacher", "report_row"):
        runs[name] = [config_value(c, name) for c in runs["config_json"]]
    if seeds is not None:
        runs, note = _only_seeds(store, runs, seeds)
        notes += [note] if note else []
    superseded = _superseded(runs)
    notes += [_superseded_note(row, runs) for _, row in superseded.iterrows()]
    runs = runs[~runs["run_id"].isin(superseded["run_id"])].copy()
    newest_axis = runs.sort_values("updated_at").groupby("name")["config_json"].last()
    axes = {name: _axis_of(name, config) for name, config in newest_axis.items()}
    runs["axis"] = runs["name"].map(axes)
    order = sorted(
        range(len(runs)),
        key=lambda i: (
            row_sort_key(runs["axis"].iloc[i], runs["name"].iloc[i]),
            seed_sort_key(runs["seed"].iloc[i]),
        ),
    )
    runs = runs.iloc[order].reset_index(drop=True)
    notes += [_status_note(run) for _, run in runs[runs["status"] != "done"].iterrows()]
    paths = runs.sort_values("updated_at")["suite_path"].dropna()
    newest_path = paths.iloc[-1] if len(paths) else None  # a run written without a path
    return Selection(
        runs=runs[[*RUN_COLUMNS, "suite_hash", "suite_path", "teacher", "report_row"]],
        rows=_rows(runs),
        superseded=superseded,
        suite_hash=chosen,
        suite_name=suite_name(newest_path),
        notes=notes,
    )
