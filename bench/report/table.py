"""The ablation table: success per in-domain task and per perturbation category for every run of
one suite, with Wilson intervals, paired McNemar tests against the default run, the matched clean
control arm, and optionally the report's published figures beside ours.

Definitions (the Markdown file repeats them):
- A cell counts episodes; `n_errors` of them ended in an error and are shown, never counted as
  failures: rate = n_success / n_valid with n_valid = n_episodes - n_errors.
- In-domain columns use the `in_domain` episodes (either arm); "average" pools them, which is the
  mean of the per-task rates when every task has the same number of episodes, as in a suite.
- Category columns use arm `perturbed`; "Total" pools every perturbed episode (the mean over all
  perturbation variants, as LIBERO-Plus defines it). The `clean` group is the same variants'
  clean twins.
- Δ vs default is the paired difference over matched episodes (same variant, arm and seed, neither
  an error), with Newcombe's paired interval and the exact McNemar p-value; `*` marks p < 0.05.
- vs blind is the same paired comparison against the run named `blind` (the convolutional BC
  baseline without images): a policy whose in-domain success is not significantly above it has
  not shown that it uses its images, so its name is marked `(≈ blind)`.
- Under each section the table states the smallest paired difference its sample sizes detect
  against the default (alpha 0.05 two-sided, power 0.8, Connor's McNemar approximation), so a
  missing `*` can be read as "no difference" or "too few episodes to tell".

Columns appear for the tasks and categories the store holds episodes of. Rows are grouped by
the run config's `axis` in the report's order (Fast-WAM `baseline` and the scripted `reference`
last). The store is read in one covering-index scan that groups every run's episodes by variant,
arm and seed into bit masks (one bit per run); counts and matched pairs against each reference run
(default, blind) are then vectorised numpy and pandas over those groups, never Python loops over
episodes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bench.core import stats
from bench.core.errors import UserError
from bench.core.vocabulary import CATEGORIES, IN_DOMAIN
from bench.report.reference import (
    ROW_ORDER,
    PublishedRow,
    load_reference,
    published_for,
    published_row_name,
)
from bench.store import Store

DEFAULT_ROW = "default"
BLIND_ROW = "blind"  # the image-free control: a policy not above it has not shown it sees
NEAR_BLIND_MARK = " (≈ blind)"
BLIND_COLUMNS = {"in_domain": "vs blind (in-domain)", "perturbed": "vs blind (Total)"}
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
GROUPS = ("in_domain", "perturbed", "clean")
AVERAGE, TOTAL = "average", "total"
COUNT_COLUMNS = ["n_episodes", "n_valid", "n_success"]
PAIR_COLUMNS = ["n_pairs", "both", "only_run", "only_default"]
BLIND_PAIR_COLUMNS = ["n_pairs", "both", "only_run", "only_blind"]
_ONLY_REFERENCE = "only_reference"  # the reference-only discordant count before it is renamed
POWER = 0.8  # the power of the detectable differences the table states
WORST_CASE_DISCORDANCE = 0.5  # psi of two independent runs at 50 % success, assumed without pairs

# One scan of the episodes in (variant, arm, seed) order (the episodes_by_variant index, no sort):
# one row per matched episode group, with bit i of each mask standing for run i of
# temp.selected_runs. `valid` marks episodes without error (success is NULL exactly for errors).
_MASKS_SQL = """
SELECT e.arm, e.task, e.category, e.level,
       SUM(1 << r.idx) AS present,
       SUM((e.success IS NOT NULL) << r.idx) AS valid,
       SUM(COALESCE(e.success, 0) << r.idx) AS won
FROM episodes AS e CROSS JOIN temp.selected_runs AS r ON r.run_id = e.run_id
GROUP BY e.variant_id, e.arm, e.seed, e.task, e.category, e.level
"""
MASK_BITS = 62  # runs per scan: the masks are sums of distinct bits in a signed 64-bit integer
KEYS = ["arm", "category", "task", "level"]


@dataclass
class AblationTable:
    """Everything the table shows, as tidy DataFrames (rates are fractions in [0, 1])."""

    runs: pd.DataFrame
    """One row per run in display order: run_id, name, axis, policy, config_hash, status."""
    cells: pd.DataFrame
    """run_id, name, axis, group, column, n_episodes, n_errors, n_valid, n_success, rate, ci_low,
    ci_high; group is `in_domain` (columns: tasks + `average`), `perturbed` or `clean` (columns:
    categories + `total`)."""
    deltas: pd.DataFrame
    """Per non-default run, group and column: n_pairs, both, only_run, only_default, delta,
    delta_ci_low, delta_ci_high, p_value, significant (empty without a default run)."""
    levels: pd.DataFrame
    """Perturbed-arm success per run, category and level (same count and rate columns)."""
    tasks: list[str]
    """In-domain tasks, sorted."""
    categories: list[str]
    """Perturbation categories present, in the report's order, then any others sorted."""
    suite_hash: str
    """The suite every run of the table was evaluated on."""
    default_run_id: str | None
    """The run named `default`, or None when the store has none."""
    notes: list[str] = field(default_factory=list)
    """Things the reader must know (runs left out, missing default row, ...), the section notes
    included."""
    blind_deltas: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Like `deltas`, against the run named `blind` for every other run, with `only_blind` in
    place of `only_default` (empty without a blind run)."""
    blind_run_id: str | None = None
    """The run named `blind`, or None when the store has none."""
    near_blind: list[str] = field(default_factory=list)
    """Names of the runs whose in-domain success is not significantly above the blind control's
    (matched pairs exist, and p >= 0.05 or Δ <= 0)."""
    section_notes: dict[str, list[str]] = field(default_factory=dict)
    """Notes printed under one section: `perturbed` (the main table) or `clean`; the statements
    of power and the runs marked ≈ blind."""

    def columns(self, group: str) -> list[str]:
        """Display columns of one group."""
        return [*self.tasks, AVERAGE] if group == "in_domain" else [*self.categories, TOTAL]


# -- building ------------------------------------------------------------------------------------


def _axis_of(name: str, config_json: str) -> str:
    if name == DEFAULT_ROW:
        return "default"
    axis = json.loads(config_json).get("axis") if config_json else None
    return str(axis) if axis else "other"


def _natural_key(text: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


def _row_sort_key(axis: str, name: str) -> tuple:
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


def select_runs(store: Store, suite_hash: str | None = None) -> tuple[pd.DataFrame, list[str]]:
    """The runs of one suite, one per name, in display order; and notes on what was left out.

    Without `suite_hash` the suite of the most recently updated run is used. When a name occurs
    twice (e.g. a config changed and was rerun), the most recently updated run keeps the name.
    """
    runs = store.runs_df()
    if runs.empty:
        raise UserError(f"{store.path}: the results store holds no runs yet; evaluate some first")
    notes: list[str] = []
    if suite_hash is None:
        suite_hash = str(runs.sort_values("updated_at")["suite_hash"].iloc[-1])
    else:
        matching = sorted({h for h in runs["suite_hash"] if str(h).startswith(suite_hash)})
        if len(matching) != 1:
            found = ", ".join(sorted(set(runs["suite_hash"])))
            raise UserError(
                f"{store.path}: --suite-hash {suite_hash!r} matches {len(matching)} suites; "
                f"expected exactly one of: {found}"
            )
        suite_hash = matching[0]
    others = runs[runs["suite_hash"] != suite_hash]
    if len(others):
        notes.append(
            f"{len(others)} run(s) on other suites left out (suite hashes: "
            f"{', '.join(sorted(set(others['suite_hash'])))}); choose one with --suite-hash"
        )
    runs = runs[runs["suite_hash"] == suite_hash].sort_values("updated_at")
    dupes = runs[runs.duplicated("name", keep="last")]
    for _, row in dupes.iterrows():
        notes.append(f"run {row.run_id} also named {row['name']!r} left out: a newer run has it")
    runs = runs.drop_duplicates("name", keep="last").copy()
    for _, row in runs[runs["status"] != "done"].iterrows():
        notes.append(f"run {row['name']!r} ({row.run_id}) has status {row.status!r}: partial")
    runs["axis"] = [_axis_of(n, c) for n, c in zip(runs["name"], runs["config_json"], strict=True)]
    order = sorted(
        range(len(runs)), key=lambda i: _row_sort_key(runs["axis"].iloc[i], runs["name"].iloc[i])
    )
    runs = runs.iloc[order].reset_index(drop=True)
    keep = ["run_id", "name", "axis", "policy", "config_hash", "code_version", "status"]
    return runs[keep + ["suite_hash"]], notes


def _with_rates(df: pd.DataFrame) -> pd.DataFrame:
    """Adds n_errors, rate and the Wilson interval to a frame of counts."""
    df = df.copy()
    for col in COUNT_COLUMNS:
        df[col] = df[col].astype("int64")
    df["n_errors"] = df["n_episodes"] - df["n_valid"]
    df["rate"] = stats.rate(df["n_success"], df["n_valid"])
    df["ci_low"], df["ci_high"] = stats.wilson_interval(df["n_success"], df["n_valid"])
    return df


def _group_frames(df: pd.DataFrame, values: list[str]) -> pd.DataFrame:
    """Sums `values` of per-(run, arm, category, task[, level]) rows into the table's groups.

    Returns run_id, group, column and the summed values.
    """
    in_domain = df["category"] == IN_DOMAIN
    parts = []
    idm = df[in_domain]
    parts.append(
        idm.groupby(["run_id", "task"], as_index=False)[values]
        .sum()
        .rename(columns={"task": "column"})
        .assign(group="in_domain")
    )
    parts.append(
        idm.groupby("run_id", as_index=False)[values]
        .sum()
        .assign(column=AVERAGE, group="in_domain")
    )
    for arm in ("perturbed", "clean"):
        sub = df[~in_domain & (df["arm"] == arm)]
        parts.append(
            sub.groupby(["run_id", "category"], as_index=False)[values]
            .sum()
            .rename(columns={"category": "column"})
            .assign(group=arm)
        )
        parts.append(
            sub.groupby("run_id", as_index=False)[values].sum().assign(column=TOTAL, group=arm)
        )
    return pd.concat(parts, ignore_index=True)


def _complete(
    df: pd.DataFrame, run_ids: list[str], table_columns: dict[str, list[str]], values: list[str]
) -> pd.DataFrame:
    """Every (run, group, column) of the table, with zero counts where nothing was recorded."""
    index = pd.MultiIndex.from_tuples(
        [(r, g, c) for r in run_ids for g in GROUPS for c in table_columns[g]],
        names=["run_id", "group", "column"],
    )
    full = df.set_index(["run_id", "group", "column"])[values].reindex(index, fill_value=0)
    return full.reset_index()


def _deltas(pairs: pd.DataFrame, only_reference: str = "only_default") -> pd.DataFrame:
    """Paired differences, Newcombe intervals and McNemar p-values from summed pair counts;
    `only_reference` names the column of pairs only the reference run won."""
    df = pairs.copy()
    for col in [*PAIR_COLUMNS[:3], only_reference]:
        df[col] = df[col].astype("int64")
    has = df["n_pairs"] > 0
    only_ref = df[only_reference]
    df["delta"] = stats.rate(df["only_run"] - only_ref, df["n_pairs"])
    df["delta_ci_low"], df["delta_ci_high"] = stats.paired_difference_interval(
        df["both"], df["only_run"], only_ref, df["n_pairs"]
    )
    df["p_value"] = np.where(has, stats.mcnemar_exact(df["only_run"], only_ref), np.nan)
    df["significant"] = has & (df["p_value"] < stats.ALPHA)
    return df


def _ordered_categories(found: set[str]) -> list[str]:
    return [c for c in CATEGORIES if c in found] + sorted(found - set(CATEGORIES))


def _bits(masks: pd.Series, runs: int) -> np.ndarray:
    """bool [rows, runs]: bit i of every mask."""
    values = masks.to_numpy(dtype=np.int64)[:, None]
    return ((values >> np.arange(runs, dtype=np.int64)) & 1).astype(bool)


def _long(
    keys: pd.DataFrame, run_ids: list[str], by: list[str], **matrices: np.ndarray
) -> pd.DataFrame:
    """Sums bool [rows, runs] matrices per `by` key and run: run_id, *by, one column per matrix."""
    frames = []
    for name, matrix in matrices.items():
        wide = pd.DataFrame(matrix.astype(np.int64), columns=run_ids)
        summed = pd.concat([keys[by], wide], axis=1).groupby(by, sort=False).sum()
        summed.columns.name = "run_id"
        frames.append(summed.stack().rename(name))
    return pd.concat(frames, axis=1).reset_index()


def _pair_long(
    groups: pd.DataFrame,
    chunk: list[str],
    reference: int,
    runs: list[int],
    valid: np.ndarray,
    won: np.ndarray,
) -> pd.DataFrame:
    """Matched-pair counts of the chunk's `runs` against its run `reference` (column indexes into
    the [rows, runs] bit matrices), summed per (run, arm, category, task)."""
    paired = valid[:, runs] & valid[:, [reference]]
    run_won, ref_won = won[:, runs], won[:, [reference]]
    return _long(
        groups,
        [chunk[i] for i in runs],
        KEYS[:3],
        n_pairs=paired,
        both=paired & run_won & ref_won,
        only_run=paired & run_won & ~ref_won,
        **{_ONLY_REFERENCE: paired & ~run_won & ref_won},
    )


def _fetch_counts(
    store: Store, run_ids: list[str], references: Sequence[str | None]
) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """Episode counts per (run, arm, category, task, level), and per reference run the
    matched-pair counts of every other run against it per (run, arm, category, task).

    The references (the default and the blind control; None entries are skipped) lead every
    scan, so each chunk of MASK_BITS runs pairs its other runs with all of them from the same
    masks; references are counted, and paired with each other, in the first scan only. Pairs
    match on variant, arm and seed, and pair only episodes where neither ended in an error. The
    pair frames have PAIR_COLUMNS with `only_reference` for the reference-only discordant count.
    """
    lead = list(dict.fromkeys(r for r in references if r is not None))
    others = [r for r in run_ids if r not in lead]
    step = MASK_BITS - len(lead)
    counts: list[pd.DataFrame] = []
    pairs: dict[str, list[pd.DataFrame]] = {ref: [] for ref in lead}
    for start in range(0, max(len(others), 1), step):
        chunk = lead + others[start : start + step]
        groups = store.query_df(_MASKS_SQL, selected_runs=chunk)
        if groups.empty:
            continue
        present = _bits(groups["present"], len(chunk))
        valid, won = _bits(groups["valid"], len(chunk)), _bits(groups["won"], len(chunk))
        first = 0 if start == 0 else len(lead)  # count the references once
        counts.append(
            _long(
                groups,
                chunk[first:],
                KEYS,
                n_episodes=present[:, first:],
                n_valid=valid[:, first:],
                n_success=won[:, first:],
            )
        )
        for j, ref in enumerate(lead):
            runs = [i for i in range(first, len(chunk)) if i != j]
            if runs:
                pairs[ref].append(_pair_long(groups, chunk, j, runs, valid, won))
    empty_counts = pd.DataFrame(columns=["run_id", *KEYS, *COUNT_COLUMNS])
    empty_pairs = pd.DataFrame(columns=["run_id", *KEYS[:3], *PAIR_COLUMNS[:3], _ONLY_REFERENCE])
    return (
        pd.concat(counts, ignore_index=True) if counts else empty_counts,
        {r: pd.concat(p, ignore_index=True) if p else empty_pairs for r, p in pairs.items()},
    )


def _run_named(runs: pd.DataFrame, name: str) -> str | None:
    """The run id of the run called `name`, or None (select_runs keeps one run per name)."""
    found = runs.loc[runs["name"] == name, "run_id"]
    return str(found.iloc[0]) if len(found) else None


def _comparison(
    pairs: pd.DataFrame,
    names: pd.DataFrame,
    runs: list[str],
    table_columns: dict[str, list[str]],
    only_reference: str,
) -> pd.DataFrame:
    """Δ, Newcombe interval and McNemar p of `runs` against one reference run, per table cell;
    the reference-only discordant count is named `only_reference` (e.g. `only_default`)."""
    columns = [*PAIR_COLUMNS[:3], only_reference]
    pairs = pairs.rename(columns={_ONLY_REFERENCE: only_reference})
    pairs = _complete(_group_frames(pairs, columns), runs, table_columns, columns)
    return names.merge(_deltas(pairs, only_reference), on="run_id", how="right")


def _near_blind(blind_deltas: pd.DataFrame) -> list[str]:
    """Runs with matched in-domain pairs with the blind control whose in-domain average is not
    significantly above it (p >= ALPHA or Δ <= 0), in table order."""
    if blind_deltas.empty:
        return []
    avg = blind_deltas[
        (blind_deltas["group"] == "in_domain")
        & (blind_deltas["column"] == AVERAGE)
        & (blind_deltas["n_pairs"] > 0)
    ]
    above = avg["significant"] & (avg["delta"] > 0)
    return list(avg.loc[~above, "name"])


def build_table(store: Store, suite_hash: str | None = None) -> AblationTable:
    """Aggregates the store into the ablation table of one suite (see the module docstring)."""
    runs, notes = select_runs(store, suite_hash)
    run_ids = list(runs["run_id"])
    default_run_id, blind_run_id = _run_named(runs, DEFAULT_ROW), _run_named(runs, BLIND_ROW)
    counts, pairs = _fetch_counts(store, run_ids, [default_run_id, blind_run_id])
    if counts.empty:
        raise UserError(
            f"{store.path}: the {len(run_ids)} run(s) of suite {runs['suite_hash'].iloc[0]} have "
            "no recorded episodes yet; evaluate them first"
        )
    tasks = sorted(set(counts.loc[counts["category"] == IN_DOMAIN, "task"]))
    categories = _ordered_categories(set(counts.loc[counts["category"] != IN_DOMAIN, "category"]))
    table_columns = {
        "in_domain": [*tasks, AVERAGE],
        "perturbed": [*categories, TOTAL],
        "clean": [*categories, TOTAL],
    }
    names = runs[["run_id", "name", "axis"]]

    cells = _complete(_group_frames(counts, COUNT_COLUMNS), run_ids, table_columns, COUNT_COLUMNS)
    cells = names.merge(_with_rates(cells), on="run_id", how="right")

    perturbed = counts[(counts["category"] != IN_DOMAIN) & (counts["arm"] == "perturbed")]
    levels = perturbed.groupby(["run_id", "category", "level"], as_index=False)[COUNT_COLUMNS].sum()
    levels = names.merge(_with_rates(levels), on="run_id")

    if default_run_id is None:
        notes.append(
            f"no run named {DEFAULT_ROW!r} among the {len(run_ids)} run(s) of this suite: "
            "the Δ vs default columns and their McNemar tests are left empty"
        )
        deltas = pd.DataFrame(columns=["run_id", "name", "group", "column", *PAIR_COLUMNS])
    else:
        others = [r for r in run_ids if r != default_run_id]
        deltas = _comparison(pairs[default_run_id], names, others, table_columns, "only_default")
    if blind_run_id is None:
        notes.append(
            f"no run named {BLIND_ROW!r} (the image-free control) among the {len(run_ids)} "
            "run(s) of this suite: the vs blind columns are left out"
        )
        blind_deltas = pd.DataFrame(
            columns=["run_id", "name", "group", "column", *BLIND_PAIR_COLUMNS]
        )
    else:
        sighted = [r for r in run_ids if r != blind_run_id]
        blind_deltas = _comparison(pairs[blind_run_id], names, sighted, table_columns, "only_blind")
    near_blind = _near_blind(blind_deltas)
    section_notes = {
        "perturbed": ([_near_blind_note(near_blind)] if blind_run_id is not None else [])
        + [
            _power_note(deltas, cells, "in_domain", AVERAGE),
            _power_note(deltas, cells, "perturbed", TOTAL),
        ],
        "clean": [_power_note(deltas, cells, "clean", TOTAL)],
    }
    return AblationTable(
        runs=runs,
        cells=cells,
        deltas=deltas,
        levels=levels,
        tasks=tasks,
        categories=categories,
        suite_hash=str(runs["suite_hash"].iloc[0]),
        default_run_id=default_run_id,
        notes=notes + [n for section in section_notes.values() for n in section],
        blind_deltas=blind_deltas,
        blind_run_id=blind_run_id,
        near_blind=near_blind,
        section_notes=section_notes,
    )


def _near_blind_note(near_blind: list[str]) -> str:
    """The note under the table that lists the runs marked ≈ blind."""
    if not near_blind:
        return (
            f"every run with matched in-domain episodes is significantly above the {BLIND_ROW!r} "
            "control in-domain (exact McNemar p < 0.05, Δ > 0)"
        )
    return (
        f"marked{NEAR_BLIND_MARK}: in-domain success not significantly above the {BLIND_ROW!r} "
        f"control (vs blind (in-domain): p ≥ 0.05 or Δ ≤ 0), i.e. not shown to use the images: "
        + ", ".join(near_blind)
    )


@dataclass(frozen=True)
class _PowerInputs:
    """What a power statement rests on: sample sizes per run, the discordance and their source."""

    n: np.ndarray
    """Matched pairs (or, without pairs, valid episodes) per run."""
    discordance: float
    """psi: the share of discordant pairs, observed or assumed."""
    unit: str
    """What n counts, for the sentence."""
    basis: str
    """Where psi comes from, for the sentence."""


def _power_inputs(
    deltas: pd.DataFrame, cells: pd.DataFrame, group: str, column: str
) -> _PowerInputs | None:
    """The inputs of the power statement of one column; None when no run has a valid episode
    there.

    With matched pairs vs the default, n is each run's pair count and psi the pooled share of
    discordant pairs; without pairs (or without discordance), n is each run's valid episodes and
    psi the worst case WORST_CASE_DISCORDANCE, said in the sentence.
    """
    worst = (
        f"worst case ψ = {WORST_CASE_DISCORDANCE} assumed (two independent runs at 50 % success)"
    )
    if not deltas.empty:
        d = deltas[(deltas["group"] == group) & (deltas["column"] == column)]
        d = d[d["n_pairs"] > 0]
        if len(d):
            n = d["n_pairs"].to_numpy(dtype=float)
            discordant = int((d["only_run"] + d["only_default"]).sum())
            if discordant:
                psi = discordant / n.sum()
                basis = f"the observed discordance ψ = {psi:.2f} (pooled over those pairs)"
                return _PowerInputs(n, psi, "matched pairs", basis)
            basis = f"no discordant pair observed, so {worst}"
            return _PowerInputs(n, WORST_CASE_DISCORDANCE, "matched pairs", basis)
    c = cells[(cells["group"] == group) & (cells["column"] == column) & (cells["n_valid"] > 0)]
    if c.empty:
        return None
    n = c["n_valid"].to_numpy(dtype=float)
    basis = f"no matched pairs with the default, so {worst}"
    return _PowerInputs(n, WORST_CASE_DISCORDANCE, "valid episodes", basis)


def _pp(d: float) -> str:
    """A detectable difference in percentage points (`±12.3 pp`), `none` when none reaches the
    power, `undefined` without pairs."""
    if np.isnan(d):
        return "undefined"
    return f"±{100 * d:.1f} pp" if np.isfinite(d) else "none"


def _power_note(deltas: pd.DataFrame, cells: pd.DataFrame, group: str, column: str) -> str:
    """One sentence: the smallest paired difference vs the default that this column's sample
    sizes detect (alpha ALPHA two-sided, power POWER), at the median and the smallest n, and what
    it assumed; a reader can then tell "no difference" from "too few episodes to tell"."""
    label = _label(group, column)
    inputs = _power_inputs(deltas, cells, group, column)
    if inputs is None:
        return f"power, {label}: no valid episodes, nothing to detect"
    median, smallest = float(np.median(inputs.n)), float(inputs.n.min())
    d_median, d_smallest = stats.detectable_paired_difference(
        [median, smallest], inputs.discordance, stats.ALPHA, POWER
    )
    if smallest == median:
        at = f"{_pp(d_median)} at n = {median:g} {inputs.unit} per run"
    else:
        at = (
            f"{_pp(d_median)} at the median n = {median:g} {inputs.unit} per run "
            f"({_pp(d_smallest)} at the smallest, n = {smallest:g})"
        )
    text = (
        f"power, {label}: the smallest paired difference vs the default detectable with "
        f"{100 * POWER:.0f} % power (α = {stats.ALPHA} two-sided, McNemar; Connor 1987 normal "
        f"approximation) is {at}, with {inputs.basis}"
    )
    if np.isinf(d_smallest):  # the smallest n is the first to run out of power
        text += "; none: at that n the difference needed exceeds ψ, the most a difference can be"
    return text


# -- formatting ----------------------------------------------------------------------------------


def _pct(x: float, signed: bool = False) -> str:
    return f"{100 * x:+.1f}" if signed else f"{100 * x:.1f}"


def format_cell(row: pd.Series) -> str:
    """`62.5 [40.1, 80.2] n=16`, with ` err=2` when episodes errored; `—` when empty."""
    if row["n_valid"] == 0:
        return f"— err={row['n_errors']}" if row["n_errors"] else "—"
    text = f"{_pct(row['rate'])} [{_pct(row['ci_low'])}, {_pct(row['ci_high'])}] n={row['n_valid']}"
    return text + (f" err={row['n_errors']}" if row["n_errors"] else "")


def format_delta(row: pd.Series) -> str:
    """`+12.5* [+3.0, +21.9] p=0.012`; `—` without matched pairs."""
    if not row["n_pairs"]:
        return "—"
    mark = "*" if row["significant"] else ""
    return (
        f"{_pct(row['delta'], True)}{mark} [{_pct(row['delta_ci_low'], True)}, "
        f"{_pct(row['delta_ci_high'], True)}] p={row['p_value']:.3g}"
    )


def _label(group: str, column: str) -> str:
    if group == "in_domain":
        return "In-domain avg" if column == AVERAGE else column
    name = "Total" if column == TOTAL else column
    return f"{name} (clean)" if group == "clean" else name


def run_label(table: AblationTable, name: str) -> str:
    """The run's name as the tables print it: with ` (≈ blind)` when it is not significantly
    above the blind control in-domain."""
    return name + NEAR_BLIND_MARK if name in table.near_blind else name


def _delta_texts(deltas: pd.DataFrame, group: str, column: str, run_ids: pd.Series) -> list[str]:
    """format_delta of one table column per run (`—` for a run without a comparison)."""
    if deltas.empty:
        return ["—"] * len(run_ids)
    rows = deltas[(deltas["group"] == group) & (deltas["column"] == column)]
    text = {row["run_id"]: format_delta(row) for _, row in rows.iterrows()}
    return [text.get(r, "—") for r in run_ids]


def display_frame(table: AblationTable, group: str, with_deltas: bool = True) -> pd.DataFrame:
    """Formatted wide frame of one group: axis, run, one text column per display column, and the
    Δ column (then the vs blind column, when there is a blind run) after `average` / `total` for
    the in-domain and perturbed groups."""
    cells = table.cells[table.cells["group"] == group].copy()
    cells["text"] = cells.apply(format_cell, axis=1)
    wide = cells.pivot(index="run_id", columns="column", values="text")
    out = table.runs[["run_id", "axis", "name"]].rename(columns={"axis": "Axis", "name": "Run"})
    out["Run"] = [run_label(table, name) for name in out["Run"]]
    for column in table.columns(group):
        out[_label(group, column)] = out["run_id"].map(wide[column])
        if column in (AVERAGE, TOTAL) and group != "clean" and with_deltas:
            label = f"Δ {_label(group, column)}"
            out[label] = _delta_texts(table.deltas, group, column, out["run_id"])
            if table.blind_run_id is not None:
                texts = _delta_texts(table.blind_deltas, group, column, out["run_id"])
                out[BLIND_COLUMNS[group]] = texts
    return out.drop(columns="run_id")


def main_frame(table: AblationTable) -> pd.DataFrame:
    """The ablation table proper: in-domain columns, then the perturbation categories."""
    in_domain = display_frame(table, "in_domain")
    perturbed = display_frame(table, "perturbed").drop(columns=["Axis", "Run"])
    return pd.concat([in_domain, perturbed], axis=1)


def reference_frame(table: AblationTable) -> pd.DataFrame:
    """Our rates beside the published ones (percent, no intervals), one row per run."""
    reference = load_reference()
    rates = table.cells.set_index(["run_id", "group", "column"])["rate"]
    rows = []
    for run_id, name in zip(table.runs["run_id"], table.runs["name"], strict=True):
        published = published_for(name, reference)
        label = run_label(table, name)
        row = {"Run": label, "Published row": published.source if published else "—"}
        columns = [("In-domain avg", "in_domain", AVERAGE)]
        columns += [(cat, "perturbed", cat) for cat in table.categories]
        columns += [("Total", "perturbed", TOTAL)]
        for label, group, column in columns:
            ours = rates[(run_id, group, column)]
            theirs = _published_value(published, group, column)
            row[f"{label} ours"] = "—" if pd.isna(ours) else _pct(ours)
            row[f"{label} published"] = "—" if theirs is None else f"{theirs:.1f}"
        rows.append(row)
    return pd.DataFrame(rows)


def _published_value(published: PublishedRow | None, group: str, column: str) -> float | None:
    """The published percent beside one of our cells, or None (clean arm, per-task columns)."""
    if published is None:
        return None
    if group == "perturbed":
        return published.total if column == TOTAL else published.categories.get(column)
    if group == "in_domain" and column == AVERAGE:
        return published.in_domain_average
    return None


def tidy_frame(table: AblationTable, reference: bool) -> pd.DataFrame:
    """One row per run, group and column with every number (the CSV file)."""
    delta_cols = ["delta", "delta_ci_low", "delta_ci_high", *PAIR_COLUMNS, "p_value", "significant"]
    keys = ["run_id", "group", "column"]
    tidy = table.cells.merge(
        table.deltas.reindex(columns=[*keys, *delta_cols]), on=keys, how="left"
    )
    blind_cols = [c if c != "only_default" else "only_blind" for c in delta_cols]
    blind = table.blind_deltas.reindex(columns=[*keys, *blind_cols])
    tidy = tidy.merge(
        blind.rename(columns={c: f"blind_{c}" for c in blind_cols}), on=keys, how="left"
    )
    tidy["near_blind"] = tidy["name"].isin(table.near_blind)
    if reference:
        published = load_reference()
        values, sources = [], []
        for name, group, column in zip(tidy["name"], tidy["group"], tidy["column"], strict=True):
            row = published_for(name, published)
            value = _published_value(row, group, column)
            values.append(np.nan if value is None else value / 100)
            sources.append(row.source if row is not None and value is not None else "")
        tidy["published_rate"], tidy["published_source"] = values, sources
    return tidy
