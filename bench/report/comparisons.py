"""Which test stands behind each Δ of the table, how large a difference it detects, which family
its p is corrected over, and whether the two rows' seeds match.

For every row and cell against a reference row (the default, or the blind control):

| the row has | the reference has | test (`test`) | Δ | shown as |
|---|---|---|---|---|
| ≥ 2 seeds | ≥ 2 seeds | `welch`: Welch's t-test over per-seed rates | mean − mean | `s=kvk` |
| one run | ≥ 2 seeds | `seeds`: the run as one more seed of the reference | rate − mean | `s=1vk` |
| ≥ 2 seeds | one run | `seeds`, the other way round | mean − rate | `s=kv1` |
| one run | one run | `mcnemar`: paired exact McNemar over matched episodes | paired Δ | `ckpt` |

so that a Δ is always the difference of the two cells the table prints, except between two
single checkpoints, where the paired difference over matched episodes is the sharper test.

`detectable` is the smallest difference the shown test detects with 80 % power at α = 0.05:
Welch's at each row's own and the reference's SD, the one-vs-seeds t at the reference's SD,
Connor's McNemar at the pair's own discordance. `family`, `p_adjusted` and
`significant_adjusted` correct for multiplicity (`bench.report.inference`): the headline cells
(In-domain avg and Total) of every row against one reference are one family, Holm-corrected;
every other cell (tasks, categories, clean arm) against it is one family, Benjamini–Hochberg-
corrected. The table's `*` is `significant_adjusted`. `seed_flag` says when a row's training
seeds are not the reference's.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bench.core import stats
from bench.report import selection as sel
from bench.report.inference import (
    CORRECTIONS,
    one_vs_seeds,
    one_vs_seeds_detectable,
    welch_detectable_difference,
)
from bench.report.table_model import AVERAGE, MCNEMAR, SEEDS, TOTAL, WELCH

POWER = 0.8  # the power of every detectable difference the table states
HEADLINE = (("in_domain", AVERAGE), ("perturbed", TOTAL))
"""(group, column) of the headline cells: one family per reference row."""
FAMILIES = {"headline": "holm", "cells": "bh"}
"""Family -> correction (`bench.report.inference.CORRECTIONS`)."""
OTHER_SEEDS, SEEDS_LACKED = "other seeds", "seeds the reference lacks"


def with_tests(
    deltas: pd.DataFrame,
    cells: pd.DataFrame,
    reference: str,
    runs: pd.DataFrame,
    only_reference: str = "only_default",
) -> pd.DataFrame:
    """Adds the seed-level comparison with the `reference` row (n_seeds, n_seeds_reference,
    welch_delta, welch_ci_low/high, welch_df, welch_p_value), the Δ the table shows (test,
    delta, delta_ci_low, delta_ci_high, p_value, significant: raw p < α), its `detectable`
    difference, the multiplicity correction (family, p_adjusted, significant_adjusted) and the
    `seed_flag` (see the module docstring). `only_reference` names the column of the pairs only
    the reference won (for the McNemar detectable difference)."""
    spread = ["seed_mean", "seed_sd", "n_seeds"]
    keys = ["group", "column"]
    ref = cells.loc[cells["name"] == reference, [*keys, *spread]]
    df = deltas.merge(cells[["name", *keys, *spread]], on=["name", *keys], how="left")
    df = df.merge(ref, on=keys, how="left", suffixes=("", "_reference"))
    df["n_seeds_reference"] = df["n_seeds_reference"].fillna(0).astype("int64")
    _add_welch(df)
    seeded = (df["n_seeds"] >= 2) & (df["n_seeds_reference"] >= 2)
    one = _add_one_vs_seeds(df)
    df["test"] = np.select([seeded, one], [WELCH, SEEDS], MCNEMAR)
    for out, welch_col, seeds_col, pair_col in (
        ("delta", "welch_delta", "seeds_delta", "pair_delta"),
        ("delta_ci_low", "welch_ci_low", "seeds_ci_low", "pair_ci_low"),
        ("delta_ci_high", "welch_ci_high", "seeds_ci_high", "pair_ci_high"),
        ("p_value", "welch_p_value", "seeds_p_value", "pair_p_value"),
    ):
        df[out] = np.select([seeded, one], [df[welch_col], df[seeds_col]], df[pair_col])
    df["significant"] = df["p_value"].notna() & (df["p_value"] < stats.ALPHA)
    df["detectable"] = [_detectable(row, only_reference) for row in df.to_dict("records")]
    adjust(df)
    flags = seed_flags(runs, reference)
    df["seed_flag"] = np.where(df["test"] == WELCH, df["name"].map(flags).fillna(""), "")
    drop = ["seed_mean", "seed_sd", "seed_mean_reference", "seed_sd_reference"]
    return df.drop(columns=drop + [c for c in df.columns if c.startswith("seeds_")])


def _add_welch(df: pd.DataFrame) -> None:
    welch = stats.welch_test(
        df["seed_mean"], df["seed_sd"], df["n_seeds"],
        df["seed_mean_reference"], df["seed_sd_reference"], df["n_seeds_reference"],
    )  # fmt: skip
    df["welch_delta"], df["welch_df"], df["welch_p_value"] = welch.delta, welch.df, welch.p_value
    df["welch_ci_low"] = np.clip(welch.ci_low, -1.0, 1.0)
    df["welch_ci_high"] = np.clip(welch.ci_high, -1.0, 1.0)


def _add_one_vs_seeds(df: pd.DataFrame) -> pd.Series:
    """The one-vs-seeds comparison (seeds_delta, seeds_ci_low/high, seeds_p_value) where one
    side has one run and the other >= 2 seeds; returns where it applies."""
    mine_one = (df["n_seeds"] == 1) & (df["n_seeds_reference"] >= 2)
    ref_one = (df["n_seeds"] >= 2) & (df["n_seeds_reference"] == 1)
    # The single run is `value`; the seeded side gives the distribution. Δ keeps its sign
    # (row minus reference): where the reference is the single run, the roles swap and flip.
    value = np.where(mine_one, df["seed_mean"], df["seed_mean_reference"])
    mean = np.where(mine_one, df["seed_mean_reference"], df["seed_mean"])
    sd = np.where(mine_one, df["seed_sd_reference"], df["seed_sd"])
    k = np.where(mine_one, df["n_seeds_reference"], df["n_seeds"])
    delta, low, high, p = one_vs_seeds(value, mean, sd, k)
    sign = np.where(mine_one, 1.0, -1.0)
    df["seeds_delta"] = sign * delta
    df["seeds_ci_low"] = np.clip(np.where(mine_one, low, -high), -1.0, 1.0)
    df["seeds_ci_high"] = np.clip(np.where(mine_one, high, -low), -1.0, 1.0)
    df["seeds_p_value"] = p
    df["seeds_sd"], df["seeds_k"] = sd, k
    return mine_one | ref_one


def _detectable(row: dict, only_reference: str) -> float:
    """The smallest difference (fraction) the row's shown test detects with POWER."""
    if row["test"] == WELCH:
        return welch_detectable_difference(row["seed_sd"], row["n_seeds"],
                                           row["seed_sd_reference"], row["n_seeds_reference"],
                                           stats.ALPHA, POWER)  # fmt: skip
    if row["test"] == SEEDS:
        return one_vs_seeds_detectable(row["seeds_sd"], row["seeds_k"], stats.ALPHA, POWER)
    n, discordant = float(row["n_pairs"]), float(row["only_run"]) + float(row[only_reference])
    if n <= 0 or discordant <= 0:
        return float("nan")
    return float(stats.detectable_paired_difference(n, discordant / n, stats.ALPHA, POWER))


def family_of(group: str, column: str) -> str:
    """`headline` for In-domain avg and Total, `cells` for every other cell."""
    return "headline" if (group, column) in HEADLINE else "cells"


def adjust(df: pd.DataFrame) -> None:
    """Adds family, p_adjusted and significant_adjusted to one reference's comparison frame."""
    df["family"] = [family_of(g, c) for g, c in zip(df["group"], df["column"], strict=True)]
    df["p_adjusted"] = np.nan
    for family, correction in FAMILIES.items():
        mask = (df["family"] == family).to_numpy()
        df.loc[mask, "p_adjusted"] = CORRECTIONS[correction](df.loc[mask, "p_value"].to_numpy())
    df["significant_adjusted"] = df["p_adjusted"].notna() & (df["p_adjusted"] < stats.ALPHA)


def family_sizes(df: pd.DataFrame) -> dict[str, int]:
    """Tests (Δ with a p) per family of one reference's comparison frame."""
    if df.empty or "family" not in df:
        return {}
    tested = df[df["p_value"].notna()]
    return {f: int((tested["family"] == f).sum()) for f in FAMILIES}


def seed_flags(runs: pd.DataFrame, reference: str) -> dict[str, str]:
    """Rows whose training seeds are not the reference's: `seeds the reference lacks` where the
    row has a seed the reference has not, `other seeds` where the reference has seeds the row
    lacks; rows with the same seeds (or no seed) are absent."""
    seeds = {
        name: {s for s in part["seed"] if not sel.no_seed(s)}
        for name, part in runs.groupby("name", sort=False)
    }
    theirs = seeds.get(reference, set())
    out: dict[str, str] = {}
    for name, mine in seeds.items():
        if name == reference or not mine or not theirs or mine == theirs:
            continue
        out[name] = SEEDS_LACKED if mine - theirs else OTHER_SEEDS
    return out


def seed_range(seeds: set | list) -> str:
    """`0–5` for consecutive integer seeds, else `0, 2, 7`."""
    values = sorted(seeds, key=sel.seed_sort_key)
    ints = all(isinstance(s, int | np.integer) for s in values)
    if ints and len(values) > 2 and values[-1] - values[0] == len(values) - 1:
        return f"{values[0]}–{values[-1]}"
    return ", ".join(map(str, values))
