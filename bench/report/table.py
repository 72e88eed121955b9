"""The ablation table: success per in-domain task and per perturbation category for every row
(configuration) of one suite, with the training seed as the replicate, comparisons against the
default row and the blind control, the matched clean arm, and optionally the report's published
figures beside ours.

Definitions (the Markdown file repeats them):
- A row is a configuration: the runs of one name, one per training seed (`bench.report.selection`
  says which runs and what happens to reruns). A run's cell counts episodes; `n_errors` of them
  ended in an error and are shown, never counted as failures: rate = n_success / n_valid with
  n_valid = n_episodes - n_errors.
- The training seed is the unit. A row with >= 2 seeds shows the mean of its per-seed rates and
  a 95 % Student-t interval over those rates (k - 1 degrees of freedom, clipped to [0, 1]); its
  Δ vs the default and vs blind is the difference of the per-seed means with Welch's unequal-
  variance t-test (Welch–Satterthwaite df) and its interval, and `*` comes from that test
  (corrected for multiplicity, below). Why: a seed is the independent replicate. Episodes of
  one checkpoint share its weights, so Wilson intervals and McNemar tests over episodes measure
  one checkpoint and understate the variance between seeds whenever seeds disagree (Colas et
  al. 2018, "How many random seeds?", test per-seed performance with Welch's t-test; rliable,
  Agarwal et al. 2021, resamples runs, not episodes). With 3 seeds the t quantile is 4.30: the
  price of honest intervals.
- When a row has one run (one seed, or an untrained reference), seed variance is not estimated
  for it: the cell is the pooled rate with the Wilson interval over its episodes. Against a row
  with >= 2 seeds its Δ takes the run as one more seed of that row's distribution (Δ = its rate
  minus their mean, t with k - 1 df at their SD times sqrt(1 + 1/k); `s=1vk`), so the Δ is the
  difference of the two cells printed. Between two single runs it is a comparison of
  checkpoints: the paired difference over matched episodes (same variant, arm and episode seed,
  neither an error) with Newcombe's paired interval and the exact McNemar p-value (`ckpt`). A
  table with one run per row says so at the top.
- Multiplicity: `*` marks a p below 0.05 after correction within its family, and the adjusted p
  stands beside the raw one: the headline cells (In-domain avg and Total) of every row against
  one reference are one family, Holm-corrected; every other cell against it (tasks, categories,
  clean arm; in the CSV) is one family, Benjamini–Hochberg-corrected
  (`bench.report.comparisons`). A Welch Δ between rows of different training seeds is flagged.
- Episode-level pairs are kept inside training seeds: a run is matched with the other row's run
  of the same training seed; two rows with no seed in common are matched on their first runs when
  one of them has a single run (so no episode is counted twice). These paired counts, summed over
  the matched seed pairs, are always in the `pair_*` columns (and a section of the Markdown when
  any row has several seeds), beside the seed-level test.
- In-domain columns use the `in_domain` episodes (either arm); "average" pools them per run.
  Category columns use arm `perturbed`; "Total" pools every perturbed episode of a run (the mean
  over all perturbation variants, as LIBERO-Plus defines it). The `clean` group is the same
  variants' clean twins.
- vs blind is the same comparison against the row named `blind` (the convolutional BC baseline
  without images): a row whose in-domain success is not significantly above it has not shown
  that it uses its images, so its name is marked `(≈ blind)`.
- Under each section the table states the smallest difference vs the default its sample sizes
  detect (alpha 0.05 two-sided, power 0.8): with seeds, Welch's test at each row's own and the
  reference's between-seed SD (`bench.report.inference`), per row in the CSV (`detectable`);
  with one seed per row, the paired difference between checkpoints (Connor's McNemar
  approximation). A missing `*` can then be read as "no difference" or "too few seeds or
  episodes to tell".

Columns appear for the tasks and categories the store holds episodes of. Rows are grouped by
the run config's `axis` in the report's order (Fast-WAM `baseline` and the scripted `reference`
last). The store is read in one covering-index scan that groups every run's episodes by variant,
arm and seed into bit masks (one bit per run); counts and matched pairs against each reference
run are then vectorised numpy and pandas over those groups, and seeds are pooled over per-run
cells, never Python loops over episodes.

This module holds the statistics. The sentences the table carries (seeds, missing rows, power)
are written by `bench.report.table_notes`; the text of its cells and its frames by
`bench.report.table_frames`; the files by `bench.report.output`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bench.core import stats
from bench.core.errors import UserError
from bench.core.vocabulary import CATEGORIES, IN_DOMAIN
from bench.report import selection as sel
from bench.report.comparisons import with_tests
from bench.report.table_model import (
    AVERAGE,
    BLIND_ROW,
    DEFAULT_ROW,
    GROUPS,
    PAIR_COLUMNS,
    TOTAL,
    AblationTable,
)
from bench.report.table_notes import (
    host_crossings,
    missing_reference_note,
    section_notes,
    seed_note,
)
from bench.store import Store

__all__ = ["AblationTable", "build_table", "seed_partners"]

COUNT_COLUMNS = ["n_episodes", "n_valid", "n_success"]
BLIND_PAIR_COLUMNS = ["n_pairs", "both", "only_run", "only_blind"]
_ONLY_REFERENCE = "only_reference"  # the reference-only discordant count before it is renamed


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


# -- counting ------------------------------------------------------------------------------------


def _with_rates(df: pd.DataFrame) -> pd.DataFrame:
    """Adds n_errors, rate and the Wilson interval to a frame of counts."""
    df = df.copy()
    for col in COUNT_COLUMNS:
        df[col] = df[col].astype("int64")
    df["n_errors"] = df["n_episodes"] - df["n_valid"]
    df["rate"] = stats.rate(df["n_success"], df["n_valid"])
    df["ci_low"], df["ci_high"] = stats.wilson_interval(df["n_success"], df["n_valid"])
    return df


def _group_frames(df: pd.DataFrame, values: list[str], key: str = "run_id") -> pd.DataFrame:
    """Sums `values` of per-(key, arm, category, task[, level]) rows into the table's groups.

    Returns key, group, column and the summed values.
    """
    in_domain = df["category"] == IN_DOMAIN
    parts = []
    idm = df[in_domain]
    parts.append(
        idm.groupby([key, "task"], as_index=False)[values]
        .sum()
        .rename(columns={"task": "column"})
        .assign(group="in_domain")
    )
    parts.append(
        idm.groupby(key, as_index=False)[values].sum().assign(column=AVERAGE, group="in_domain")
    )
    for arm in ("perturbed", "clean"):
        sub = df[~in_domain & (df["arm"] == arm)]
        parts.append(
            sub.groupby([key, "category"], as_index=False)[values]
            .sum()
            .rename(columns={"category": "column"})
            .assign(group=arm)
        )
        parts.append(sub.groupby(key, as_index=False)[values].sum().assign(column=TOTAL, group=arm))
    return pd.concat(parts, ignore_index=True)


def _complete(
    df: pd.DataFrame,
    ids: list[str],
    table_columns: dict[str, list[str]],
    values: list[str],
    key: str = "run_id",
) -> pd.DataFrame:
    """Every (key, group, column) of the table, with zero counts where nothing was recorded."""
    index = pd.MultiIndex.from_tuples(
        [(r, g, c) for r in ids for g in GROUPS for c in table_columns[g]],
        names=[key, "group", "column"],
    )
    full = df.set_index([key, "group", "column"])[values].reindex(index, fill_value=0)
    return full.reset_index()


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
    runs: list[int],
    partners: list[int],
    valid: np.ndarray,
    won: np.ndarray,
) -> pd.DataFrame:
    """Matched-pair counts of the chunk's `runs` against their `partners` (run i against
    partners[i]; column indexes into the [rows, runs] bit matrices), summed per (run, arm,
    category, task)."""
    paired = valid[:, runs] & valid[:, partners]
    run_won, ref_won = won[:, runs], won[:, partners]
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
    store: Store, run_ids: list[str], partners: dict[str, dict[str, str]]
) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """Episode counts per (run, arm, category, task, level), and per reference row the
    matched-pair counts per (run, arm, category, task) of every run against its partner run of
    that row (`partners[row][run_id]`).

    The partner runs lead every scan (so each chunk can pair against them) and are counted in the
    first chunk only; the other runs fill the remaining mask bits, chunk by chunk. Pair frames
    have PAIR_COLUMNS with `only_reference` for the reference-only discordant count.
    """
    lead = [r for r in run_ids if any(r in p.values() for p in partners.values())]
    if len(lead) >= MASK_BITS:
        raise UserError(
            f"{len(lead)} runs of the reference rows: more than the {MASK_BITS - 1} one scan "
            "can pair against; tabulate fewer seeds"
        )
    others = [r for r in run_ids if r not in lead]
    step = MASK_BITS - len(lead)
    counts: list[pd.DataFrame] = []
    pairs: dict[str, list[pd.DataFrame]] = {ref: [] for ref in partners}
    for start in range(0, max(len(others), 1), step):
        chunk = lead + others[start : start + step]
        groups = store.query_df(_MASKS_SQL, selected_runs=chunk)
        if groups.empty:
            continue
        present = _bits(groups["present"], len(chunk))
        valid, won = _bits(groups["valid"], len(chunk)), _bits(groups["won"], len(chunk))
        first = 0 if start == 0 else len(lead)  # count the lead runs once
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
        for ref, partner_of in partners.items():
            runs = [i for i in range(first, len(chunk)) if chunk[i] in partner_of]
            if runs:
                columns = [chunk.index(partner_of[chunk[i]]) for i in runs]
                pairs[ref].append(_pair_long(groups, chunk, runs, columns, valid, won))
    empty_counts = pd.DataFrame(columns=["run_id", *KEYS, *COUNT_COLUMNS])
    empty_pairs = pd.DataFrame(columns=["run_id", *KEYS[:3], *PAIR_COLUMNS[:3], _ONLY_REFERENCE])
    return (
        pd.concat(counts, ignore_index=True) if counts else empty_counts,
        {r: pd.concat(p, ignore_index=True) if p else empty_pairs for r, p in pairs.items()},
    )


# -- seeds ---------------------------------------------------------------------------------------


def seed_partners(mine: pd.DataFrame, theirs: pd.DataFrame) -> dict[str, str]:
    """Which run of the reference row (`theirs`) each run of a row (`mine`) is paired with,
    episode by episode: the run of the same training seed; when the rows share no seed and one of
    them has a single run, the first runs of both (each run pairs at most once, so no episode is
    counted twice). Frames hold run_id and seed, seeds ascending."""
    by_seed = {
        sel.seed_sort_key(s): r for s, r in zip(theirs["seed"], theirs["run_id"], strict=True)
    }
    common = {
        run: by_seed[sel.seed_sort_key(seed)]
        for seed, run in zip(mine["seed"], mine["run_id"], strict=True)
        if sel.seed_sort_key(seed) in by_seed
    }
    if common or min(len(mine), len(theirs)) != 1:
        return common
    return {str(mine["run_id"].iloc[0]): str(theirs["run_id"].iloc[0])}


def _pool_seeds(per_run: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Pools per-run cells (counts and rate) into one cell per `keys` (a table row's cell).

    Adds n_seeds (runs with a valid episode there), seed_mean and seed_sd (ddof 1) of their
    rates, the pooled rate with its Wilson interval (pooled_rate, wilson_low, wilson_high), the
    Student-t interval over the seeds (t_low, t_high, unclipped), and the cell's own rate, ci_low,
    ci_high and `interval`: the seed mean with the t interval (clipped to [0, 1]) with >= 2
    seeds, else the pooled rate with the Wilson interval.
    """
    summed = per_run.groupby(keys, sort=False)[COUNT_COLUMNS].sum()
    seeded = per_run[per_run["n_valid"] > 0].groupby(keys, sort=False)["rate"]
    spread = seeded.agg(n_seeds="count", seed_mean="mean", seed_sd="std")
    out = _with_rates(summed.join(spread).reset_index())
    out["n_seeds"] = out["n_seeds"].fillna(0).astype("int64")
    out = out.rename(
        columns={"rate": "pooled_rate", "ci_low": "wilson_low", "ci_high": "wilson_high"}
    )
    out["t_low"], out["t_high"] = stats.t_interval(out["seed_mean"], out["seed_sd"], out["n_seeds"])
    multi = out["n_seeds"] >= 2
    out["rate"] = np.where(multi, out["seed_mean"], out["pooled_rate"])
    out["ci_low"] = np.where(multi, out["t_low"].clip(0.0, 1.0), out["wilson_low"])
    out["ci_high"] = np.where(multi, out["t_high"].clip(0.0, 1.0), out["wilson_high"])
    out["interval"] = np.where(multi, "t", "wilson")
    return out


def _deltas(pairs: pd.DataFrame, only_reference: str = "only_default") -> pd.DataFrame:
    """Paired differences (pair_delta), Newcombe intervals and McNemar p-values from summed pair
    counts; `only_reference` names the column of pairs only the reference row won."""
    df = pairs.copy()
    for col in [*PAIR_COLUMNS[:3], only_reference]:
        df[col] = df[col].astype("int64")
    has = df["n_pairs"] > 0
    only_ref = df[only_reference]
    df["pair_delta"] = stats.rate(df["only_run"] - only_ref, df["n_pairs"])
    df["pair_ci_low"], df["pair_ci_high"] = stats.paired_difference_interval(
        df["both"], df["only_run"], only_ref, df["n_pairs"]
    )
    df["pair_p_value"] = np.where(has, stats.mcnemar_exact(df["only_run"], only_ref), np.nan)
    df["pair_significant"] = has & (df["pair_p_value"] < stats.ALPHA)
    return df


def _comparison(
    pairs: pd.DataFrame,
    runs: pd.DataFrame,
    cells: pd.DataFrame,
    reference: str,
    table_columns: dict[str, list[str]],
    only_reference: str,
) -> pd.DataFrame:
    """Δ of every other row against the `reference` row, per table cell: the episode-level pairs
    summed over the matched seed pairs, then the test the table shows
    (`bench.report.comparisons.with_tests`)."""
    others = [n for n in dict.fromkeys(runs["name"]) if n != reference]
    columns = [*PAIR_COLUMNS[:3], only_reference]
    pairs = pairs.rename(columns={_ONLY_REFERENCE: only_reference})
    pairs = pairs.assign(name=pairs["run_id"].map(runs.set_index("run_id")["name"]))
    grouped = _group_frames(pairs, columns, key="name") if len(pairs) else pairs
    full = _complete(grouped.reindex(columns=["name", "group", "column", *columns]), others,
                     table_columns, columns, key="name")  # fmt: skip
    axes = runs.drop_duplicates("name")[["name", "axis"]]
    deltas = axes.merge(_deltas(full, only_reference), on="name", how="right")
    return with_tests(deltas, cells, reference, runs, only_reference)


def _partners(runs: pd.DataFrame, reference: str) -> dict[str, str]:
    """seed_partners of every other row's runs against the reference row's runs."""
    theirs = runs[runs["name"] == reference]
    out: dict[str, str] = {}
    for _, mine in runs[runs["name"] != reference].groupby("name", sort=False):
        out.update(seed_partners(mine, theirs))
    return out


def _pair_seeds(runs: pd.DataFrame, partners: dict[str, str]) -> dict[str, str]:
    """Per row, the seed pairs its episode-level comparison matched (`0v0, 1v1`), for the
    reader; `none` where no run was paired."""
    seed_of = dict(zip(runs["run_id"], runs["seed"], strict=True))
    text: dict[str, list[str]] = {}
    for run_id, name in zip(runs["run_id"], runs["name"], strict=True):
        if run_id in partners:
            pair = f"{_seed_label(seed_of[run_id])}v{_seed_label(seed_of[partners[run_id]])}"
            text.setdefault(name, []).append(pair)
    return {name: ", ".join(v) for name, v in text.items()}


def _seed_label(seed: object) -> str:
    return "-" if sel.no_seed(seed) else str(seed)


# -- building ------------------------------------------------------------------------------------


def _near_blind(blind_deltas: pd.DataFrame) -> list[str]:
    """Rows with a comparison with the blind control whose in-domain average is not
    significantly above it (Holm-adjusted p >= ALPHA or Δ <= 0), in table order."""
    if blind_deltas.empty:
        return []
    avg = blind_deltas[
        (blind_deltas["group"] == "in_domain")
        & (blind_deltas["column"] == AVERAGE)
        & blind_deltas["delta"].notna()
    ]
    above = avg["significant_adjusted"] & (avg["delta"] > 0)
    return list(avg.loc[~above, "name"])


def _table_columns(counts: pd.DataFrame) -> tuple[list[str], list[str], dict[str, list[str]]]:
    """Tasks, categories and every group's display columns found in the counts."""
    tasks = sorted(set(counts.loc[counts["category"] == IN_DOMAIN, "task"]))
    categories = _ordered_categories(set(counts.loc[counts["category"] != IN_DOMAIN, "category"]))
    return (
        tasks,
        categories,
        {
            "in_domain": [*tasks, AVERAGE],
            "perturbed": [*categories, TOTAL],
            "clean": [*categories, TOTAL],
        },
    )


def _reference_deltas(
    found: sel.Selection,
    counts_pairs: dict[str, pd.DataFrame],
    cells: pd.DataFrame,
    reference: str | None,
    table_columns: dict[str, list[str]],
    only_reference: str,
) -> pd.DataFrame:
    """The comparison frame of every row with one reference row (empty without it)."""
    if reference is None:
        pair_cols = PAIR_COLUMNS if only_reference == "only_default" else BLIND_PAIR_COLUMNS
        return pd.DataFrame(columns=["name", "group", "column", *pair_cols, "delta", "test"])
    deltas = _comparison(
        counts_pairs[reference], found.runs, cells, reference, table_columns, only_reference
    )
    paired = _pair_seeds(found.runs, _partners(found.runs, reference))
    deltas["pair_seeds"] = deltas["name"].map(paired).fillna("none")
    return deltas


def build_table(
    store: Store,
    suite_hash: str | None = None,
    seeds: tuple[int, ...] | None = None,
    against: str = DEFAULT_ROW,
) -> AblationTable:
    """Aggregates the store into the ablation table of one suite (see the module docstring),
    of the given training seeds only when `seeds` is set. The Δ columns compare every row with
    the row named `against` (the default row unless another is asked for, e.g. the plain twin
    of an augmented row)."""
    found = sel.select_runs(store, suite_hash, seeds)
    runs = found.runs
    names = list(found.rows["name"])
    if against != DEFAULT_ROW and against not in names:
        raise UserError(f"--against {against!r}: no such row in this suite's table (rows: "
                        f"{', '.join(names)})")  # fmt: skip
    references = [r for r in dict.fromkeys((against, BLIND_ROW)) if r in names]
    partners = {ref: _partners(runs, ref) for ref in references}
    counts, pairs = _fetch_counts(store, list(runs["run_id"]), partners)
    if counts.empty:
        raise UserError(
            f"{store.path}: the {len(runs)} run(s) of suite {found.suite_hash} have "
            "no recorded episodes yet; evaluate them first"
        )
    tasks, categories, table_columns = _table_columns(counts)
    run_names = runs[["run_id", "name", "axis", "seed"]]

    per_run = _complete(_group_frames(counts, COUNT_COLUMNS), list(runs["run_id"]), table_columns,
                        COUNT_COLUMNS)  # fmt: skip
    seed_cells = run_names.merge(_with_rates(per_run), on="run_id", how="right")
    cells = _pool_seeds(seed_cells, ["name", "axis", "group", "column"])

    perturbed = counts[(counts["category"] != IN_DOMAIN) & (counts["arm"] == "perturbed")]
    run_levels = perturbed.groupby(["run_id", "category", "level"], as_index=False)[COUNT_COLUMNS]
    seed_levels = run_names.merge(_with_rates(run_levels.sum()), on="run_id")
    levels = _pool_seeds(seed_levels, ["name", "axis", "category", "level"])

    default = against if against in names else None
    blind = BLIND_ROW if BLIND_ROW in names else None
    missing = [r for r in (against, BLIND_ROW) if r not in names]
    other_host, host_notes = host_crossings(runs, store.run_hosts()[0], default)
    notes = found.notes + missing_reference_note(missing) + host_notes
    if against != DEFAULT_ROW:
        notes.insert(0, f"every Δ column compares a row with the row {against!r} (`--against "
                        f"{against}`), not with the default")  # fmt: skip
    deltas = _reference_deltas(found, pairs, cells, default, table_columns, "only_default")
    blind_deltas = _reference_deltas(found, pairs, cells, blind, table_columns, "only_blind")
    near_blind = _near_blind(blind_deltas)
    versus = "the default" if against == DEFAULT_ROW else f"{against!r}"
    notes_under = section_notes(deltas, cells, seed_cells, blind is not None, near_blind,
                                versus, blind_deltas, default)  # fmt: skip
    return AblationTable(
        rows=found.rows,
        runs=runs,
        cells=cells,
        deltas=deltas,
        levels=levels,
        tasks=tasks,
        categories=categories,
        suite_hash=found.suite_hash,
        default_name=default,
        notes=[seed_note(found.rows), *notes]
        + [n for section in notes_under.values() for n in section],
        blind_deltas=blind_deltas,
        blind_name=blind,
        near_blind=near_blind,
        other_host=other_host,
        section_notes=notes_under,
        seed_cells=seed_cells,
        seed_levels=seed_levels,
        superseded=found.superseded,
        suite_name=found.suite_name,
    )
