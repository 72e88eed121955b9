"""The ablation table rendered: its cells and Δ as text (`62.5 [40.1, 80.2] s=3 n=48`), and the
frames the files are made of: the main table, the clean arm, the episode-level pairs, ours beside
the published figures, and the tidy CSV frames (`bench.report.output` writes them as Markdown,
CSV and LaTeX).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bench.report.reference import PublishedRow, load_reference, published_for
from bench.report.table_model import (
    AVERAGE,
    BLIND_COLUMNS,
    NEAR_BLIND_MARK,
    OTHER_HOST_MARK,
    PAIR_COLUMNS,
    SEEDS,
    TOTAL,
    WELCH,
    AblationTable,
    column_label,
)

# -- formatting ----------------------------------------------------------------------------------


def _pct(x: float, signed: bool = False) -> str:
    return f"{100 * x:+.1f}" if signed else f"{100 * x:.1f}"


def format_cell(row: pd.Series) -> str:
    """`62.5 [40.1, 80.2] n=16` (one seed: Wilson), `62.5 [40.1, 80.2] s=3 n=48` (mean of 3
    seeds, t interval, 48 valid episodes over them), with ` err=2` when episodes errored; `—`
    when empty."""
    if row["n_valid"] == 0:
        return f"— err={row['n_errors']}" if row["n_errors"] else "—"
    seeds = f" s={row['n_seeds']}" if row["n_seeds"] >= 2 else ""
    text = f"{_pct(row['rate'])} [{_pct(row['ci_low'])}, {_pct(row['ci_high'])}]{seeds}"
    text += f" n={row['n_valid']}"
    return text + (f" err={row['n_errors']}" if row["n_errors"] else "")


SEED_FLAG_MARK = "‡"  # a Welch Δ between rows whose training seeds differ (table_notes says which)


def format_delta(row: pd.Series, mark_checkpoints: bool = False) -> str:
    """`+12.5* [+3.0, +21.9] p=0.012 p_adj=0.036 s=3v3` (Welch over 3 and 3 seeds; `‡` after it
    when the rows' seeds differ), `... s=1v6` (one run against six seeds) or `... p=0.012
    p_adj=0.036` (paired McNemar between checkpoints; ` ckpt` after it with `mark_checkpoints`,
    in a table that also has seed-level tests); `—` without a comparison. `*` marks the adjusted
    p (`bench.report.comparisons`) below 0.05."""
    if pd.isna(row["delta"]):
        return "—"
    mark = "*" if row.get("significant_adjusted", row["significant"]) else ""
    p = "p=n/a" if pd.isna(row["p_value"]) else f"p={row['p_value']:.3g}"
    adjusted = row.get("p_adjusted", np.nan)
    if not pd.isna(adjusted):
        p += f" p_adj={adjusted:.3g}"
    text = (
        f"{_pct(row['delta'], True)}{mark} [{_pct(row['delta_ci_low'], True)}, "
        f"{_pct(row['delta_ci_high'], True)}] {p}"
    )
    if row.get("test") in (WELCH, SEEDS):
        flag = SEED_FLAG_MARK if row.get("seed_flag") else ""
        return text + f" s={row['n_seeds']}v{row['n_seeds_reference']}{flag}"
    return text + (" ckpt" if mark_checkpoints else "")


def format_pairs(row: pd.Series) -> str:
    """The episode-level paired comparison: `+12.5 [+3.0, +21.9] p=0.012 n=150 (0v0, 1v1)`."""
    if not row["n_pairs"]:
        return "—"
    return (
        f"{_pct(row['pair_delta'], True)} [{_pct(row['pair_ci_low'], True)}, "
        f"{_pct(row['pair_ci_high'], True)}] p={row['pair_p_value']:.3g} n={row['n_pairs']} "
        f"({row['pair_seeds']})"
    )


def run_label(table: AblationTable, name: str) -> str:
    """The row's name as the tables print it: with ` (≈ blind)` when it is not significantly
    above the blind control in-domain, ` (other host)` when its Δ compares trainings of two
    host classes."""
    label = name + NEAR_BLIND_MARK if name in table.near_blind else name
    return label + OTHER_HOST_MARK if name in table.other_host else label


def _delta_texts(
    table: AblationTable, deltas: pd.DataFrame, group: str, column: str, pairs: bool = False
) -> list[str]:
    """format_delta (or, with `pairs`, format_pairs) of one table column per row (`—` for a row
    without a comparison)."""
    names = table.rows["name"]
    if deltas.empty:
        return ["—"] * len(names)
    rows = deltas[(deltas["group"] == group) & (deltas["column"] == column)]
    mark = table.has_seeds
    text = {
        row["name"]: format_pairs(row) if pairs else format_delta(row, mark)
        for _, row in rows.iterrows()
    }
    return [text.get(n, "—") for n in names]


def display_frame(table: AblationTable, group: str, with_deltas: bool = True) -> pd.DataFrame:
    """Formatted wide frame of one group: axis, row, one text column per display column, and the
    Δ column (then the vs blind column, when there is a blind row) after `average` / `total` for
    the in-domain and perturbed groups."""
    cells = table.cells[table.cells["group"] == group].copy()
    cells["text"] = cells.apply(format_cell, axis=1)
    wide = cells.pivot(index="name", columns="column", values="text")
    out = table.rows[["name", "axis"]].rename(columns={"axis": "Axis"})
    out["Run"] = [run_label(table, name) for name in out["name"]]
    for column in table.columns(group):
        out[column_label(group, column)] = out["name"].map(wide[column])
        if column in (AVERAGE, TOTAL) and group != "clean" and with_deltas:
            out[f"Δ {column_label(group, column)}"] = _delta_texts(
                table, table.deltas, group, column
            )
            if table.blind_name is not None:
                texts = _delta_texts(table, table.blind_deltas, group, column)
                out[BLIND_COLUMNS[group]] = texts
    return out.drop(columns="name")


def main_frame(table: AblationTable) -> pd.DataFrame:
    """The ablation table proper: in-domain columns, then the perturbation categories."""
    in_domain = display_frame(table, "in_domain")
    perturbed = display_frame(table, "perturbed").drop(columns=["Axis", "Run"])
    return pd.concat([in_domain, perturbed], axis=1)


def pairs_frame(table: AblationTable) -> pd.DataFrame:
    """The episode-level paired comparisons within training seeds (Δ over matched episodes of
    runs of the same seed, summed over the seed pairs): In-domain avg and Total vs the default
    and vs blind, one line per row."""
    out = table.rows[["axis"]].rename(columns={"axis": "Axis"})
    out["Run"] = [run_label(table, name) for name in table.rows["name"]]
    for group, column in (("in_domain", AVERAGE), ("perturbed", TOTAL)):
        label = column_label(group, column)
        out[f"Δ {label}, pairs"] = _delta_texts(table, table.deltas, group, column, pairs=True)
        if table.blind_name is not None:
            texts = _delta_texts(table, table.blind_deltas, group, column, pairs=True)
            out[f"{BLIND_COLUMNS[group]}, pairs"] = texts
    return out


def reference_frame(table: AblationTable) -> pd.DataFrame:
    """Our rates beside the published ones (percent, no intervals), one line per row."""
    reference = load_reference()
    rates = table.cells.set_index(["name", "group", "column"])["rate"]
    rows = []
    for name in table.rows["name"]:
        published = published_for(name, reference)
        row = {
            "Run": run_label(table, name),
            "Published row": published.source if published else "—",
        }
        columns = [("In-domain avg", "in_domain", AVERAGE)]
        columns += [(cat, "perturbed", cat) for cat in table.categories]
        columns += [("Total", "perturbed", TOTAL)]
        for label, group, column in columns:
            ours = rates[(name, group, column)]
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


DELTA_COLUMNS = [
    "test", "delta", "delta_ci_low", "delta_ci_high", "p_value", "significant", "family",
    "p_adjusted", "significant_adjusted", "detectable", "seed_flag",
    "n_seeds_reference", "welch_delta", "welch_ci_low", "welch_ci_high", "welch_df",
    "welch_p_value", *PAIR_COLUMNS, "pair_delta", "pair_ci_low", "pair_ci_high", "pair_p_value",
    "pair_significant", "pair_seeds",
]  # fmt: skip
"""The comparison columns of the CSV (prefixed `blind_` for the comparison with blind)."""


def tidy_frame(table: AblationTable, reference: bool) -> pd.DataFrame:
    """One line per row, group and column with every number (ablation_table.csv)."""
    keys = ["name", "group", "column"]
    seeds = table.rows[["name", "n_runs", "seeds", "run_ids"]]
    tidy = table.cells.merge(seeds, on="name", how="left")
    tidy = tidy.merge(table.deltas.reindex(columns=[*keys, *DELTA_COLUMNS]), on=keys, how="left")
    blind_cols = [c if c != "only_default" else "only_blind" for c in DELTA_COLUMNS]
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


def seeds_frame(table: AblationTable) -> pd.DataFrame:
    """One line per run (training seed), group and column: the per-seed counts, rate and Wilson
    interval with the run's id and commit (ablation_seeds.csv)."""
    runs = table.runs[["run_id", "code_version", "status"]]
    return table.seed_cells.merge(runs, on="run_id", how="left")
