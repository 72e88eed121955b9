"""How far a row's training seeds spread, and how much of that spread the episodes explain.

A row's per-seed rates differ for two reasons: each seed is a different trained policy (the
recipe's own seed-to-seed variation), and each rate is estimated from a finite number of episodes
(binomial sampling). With 50 episodes at 80 % success the second alone gives one seed's rate an
SD of about 5.7 points, so an observed SD of 8 over seeds says little about the recipe until that
floor is taken out. The table's "Seed spread" section shows, for each row with >= 2 seeds, in the
in-domain average and in Total:

- the per-seed rates and their SD (ddof 1), the SD the table's t intervals and Welch tests use;
- the episode-noise SD: sqrt(mean over seeds of p_s (1 - p_s) / (n_s - 1)), the unbiased estimate
  of the binomial variance of one seed's rate (p_s its rate, n_s its valid episodes);
- the between-seed SD beyond episodes, sqrt(max(0, SD^2 - noise^2)): the method-of-moments
  estimate of the variance component of a one-way random-effects model (seeds as groups), 0 where
  the episodes explain all of the spread;
- Brown–Forsythe's test that the row's spread equals the reference row's (Levene's test centred
  on the medians, robust to non-normal rates: scipy.stats.levene(center="median")); it needs
  >= 3 seeds on each side and has little power with few seeds, so a large p is no evidence of
  equal spread.

It lives in the report, not in `bench.core`, because `bench.core` is hashed into every job's key.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as sps

from bench.report.inference import holm
from bench.report.table_model import AblationTable

SPREAD_COLUMNS = (("in_domain", "average", "In-domain avg"), ("perturbed", "total", "Total"))
"""(group, column, label) of the cells whose seed spread the section shows."""

SPREAD_LEGEND = (
    "Rows with ≥ 2 training seeds. Per-seed rates in seed order (seed: %); SD over seeds (ddof 1, "
    "the SD of the seed-level intervals and tests); episode noise: the SD that the episodes alone "
    "give one seed's rate, sqrt(mean p(1 − p)/(n − 1)) over the seeds; beyond episodes: "
    "sqrt(max(0, SD² − noise²)), the seed-to-seed SD of the recipe itself (one-way random-effects "
    "moments); spread vs the reference row: Brown–Forsythe's test (Levene's, median-centred) that "
    "the row's per-seed rates spread as much as the reference row's (≥ 3 seeds each; with few "
    "seeds it has little power), p raw and p_adj (Holm over this section's tests, its family)."
)


def episode_noise_sd(rates: np.ndarray, n_valid: np.ndarray) -> float:
    """SD of one seed's rate from binomial sampling alone, averaged over the seeds' variances:
    sqrt(mean(p (1 - p) / (n - 1))); NaN without a seed of >= 2 valid episodes."""
    p, n = np.asarray(rates, dtype=float), np.asarray(n_valid, dtype=float)
    ok = n >= 2
    if not ok.any():
        return float("nan")
    return float(np.sqrt(np.mean(p[ok] * (1 - p[ok]) / (n[ok] - 1))))


def excess_sd(sd: float, noise_sd: float) -> float:
    """Between-seed SD beyond episode noise, sqrt(max(0, sd^2 - noise_sd^2)); NaN if either is."""
    if np.isnan(sd) or np.isnan(noise_sd):
        return float("nan")
    return float(np.sqrt(max(0.0, sd**2 - noise_sd**2)))


def spread_p_value(rates: np.ndarray, reference: np.ndarray) -> float:
    """Brown–Forsythe p that two sets of per-seed rates have the same spread; NaN with fewer
    than three seeds on a side (with two, both absolute deviations from the median are equal,
    the within-group variance is zero and the test degenerates) or no spread at all."""
    a, b = np.asarray(rates, dtype=float), np.asarray(reference, dtype=float)
    if len(a) < 3 or len(b) < 3 or (np.ptp(a) == 0 and np.ptp(b) == 0):
        return float("nan")
    return float(sps.levene(a, b, center="median").pvalue)


def spread_frame(table: AblationTable) -> pd.DataFrame:
    """One line per (row with >= 2 seeds, spread column): per-seed rates, the table's own mean
    and SD over them, episode noise, the SD beyond episodes and the spread test against the
    table's reference row (the default, or the `--against` row)."""
    reference = table.default_name
    seeds = table.seed_cells[table.seed_cells["n_valid"] > 0]
    pooled = table.cells.set_index(["name", "group", "column"])
    lines = []
    for axis, name in _multi_seed_rows(table):
        for group, column, label in SPREAD_COLUMNS:
            own = _seed_rates(seeds, name, group, column)
            if len(own) < 2:
                continue
            ref = _seed_rates(seeds, reference, group, column)
            cell = pooled.loc[(name, group, column)]
            lines.append(_spread_line(axis, name, label, own, cell, ref, reference))
    return _with_holm(pd.DataFrame(lines), reference)


def _with_holm(frame: pd.DataFrame, reference: str | None) -> pd.DataFrame:
    """Adds Holm's adjustment over the section's spread tests (one family) beside the raw p."""
    if frame.empty:
        return frame
    raw = frame.pop("_p").to_numpy(dtype=float)
    column = f"Spread vs {reference or '—'} p"
    texts = ["—" if np.isnan(q) else f"{q:.3g}" for q in holm(raw)]
    frame.insert(list(frame.columns).index(column) + 1, f"{column}_adj", texts)
    return frame


def _multi_seed_rows(table: AblationTable) -> list[tuple[str, str]]:
    """(axis, name) of the rows with >= 2 runs, in the table's row order."""
    rows = table.rows[table.rows["n_runs"] >= 2]
    return list(zip(rows["axis"], rows["name"], strict=True))


def _seed_rates(cells: pd.DataFrame, name: str, group: str, column: str) -> pd.DataFrame:
    """The per-seed cells of one row and table column, in seed order."""
    mask = (cells["name"] == name) & (cells["group"] == group) & (cells["column"] == column)
    return cells[mask].sort_values("seed", na_position="last")


def _spread_line(
    axis: str, name: str, label: str, own: pd.DataFrame, cell: pd.Series, ref: pd.DataFrame,
    reference: str | None,
) -> dict[str, object]:  # fmt: skip
    """One line of the section: the formatted per-seed rates and the spread figures (in pp);
    mean and SD are the pooled cell's (`seed_mean`, `seed_sd`), those of its t interval."""
    rates = own["rate"].to_numpy(dtype=float)
    sd = float(cell["seed_sd"])
    noise = episode_noise_sd(rates, own["n_valid"].to_numpy())
    per_seed = ", ".join(
        f"{'-' if pd.isna(s) else int(s)}: {100 * r:.0f}"
        for s, r in zip(own["seed"], rates, strict=True)
    )
    is_reference = name == reference
    p = float("nan") if is_reference else spread_p_value(rates, ref["rate"].to_numpy(dtype=float))
    return {
        "Axis": axis,
        "Run": name,
        "Column": label,
        "Seeds": len(rates),
        "Per-seed %": per_seed,
        "Mean": round(100 * float(cell["seed_mean"]), 1),
        "SD (pp)": round(100 * sd, 1),
        "Episode noise (pp)": round(100 * noise, 1),
        "Beyond episodes (pp)": round(100 * excess_sd(sd, noise), 1),
        f"Spread vs {reference or '—'} p": "—" if is_reference or np.isnan(p) else f"{p:.3g}",
        "n per seed": int(np.median(own["n_valid"])),
        "_p": p,
    }
