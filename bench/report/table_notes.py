"""What the ablation table tells its reader besides its cells: how many training seeds each row
has, which reference row is missing, which rows are marked ≈ blind, which Δ compare trainings of
two host classes, and under each section the smallest difference vs the default its sample sizes
detect (the statement of power).

`bench.report.table.build_table` puts these sentences in `AblationTable.notes` and
`AblationTable.section_notes`; the files print them (`bench.report.output`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from bench.core import stats
from bench.report.comparisons import POWER, SEEDS_LACKED, family_sizes, seed_range
from bench.report.inference import welch_detectable_difference
from bench.report.selection import no_seed
from bench.report.table_model import (
    AVERAGE,
    BLIND_ROW,
    DEFAULT_ROW,
    NEAR_BLIND_MARK,
    OTHER_HOST_MARK,
    TOTAL,
    WELCH,
    column_label,
)

WORST_CASE_DISCORDANCE = 0.5  # psi of two independent runs at 50 % success, assumed without pairs


def host_crossings(
    runs: pd.DataFrame, roles: dict[str, dict[str, list[str]]], reference: str | None
) -> tuple[list[str], list[str]]:
    """(rows, notes): the rows whose Δ vs `reference` compares runs trained (or, trained
    policies, evaluated) on different host classes, and the note saying so. Only recorded
    classes count: a run of unknown host (stored before hosts were) is not guessed at, and an
    untrained reference has no training host."""
    from bench.core.host import UNKNOWN, UNTRAINED

    known: dict[str, dict[str, set[str]]] = {}
    for run_id, name in zip(runs["run_id"], runs["name"], strict=True):
        hosts = roles.get(run_id, {})
        trained = [h for h in hosts.get("train", []) if h not in (UNKNOWN, UNTRAINED)]
        mine = known.setdefault(name, {"train": set(), "eval": set()})
        mine["train"].update(trained)
        if trained:  # where an untrained policy ran changes nothing it does
            mine["eval"].update(h for h in hosts.get("eval", []) if h != UNKNOWN)
    theirs = known.get(reference or "")
    if not theirs or not theirs["train"]:
        return [], []
    crossing = [n for n, mine in known.items() if n != reference and any(
        mine[r] and theirs[r] and len(mine[r] | theirs[r]) > 1 for r in ("train", "eval"))]
    if not crossing:
        return [], []
    described = "; ".join(
        f"{n}: trained on {', '.join(sorted(known[n]['train']))}, evaluated on "
        f"{', '.join(sorted(known[n]['eval'])) or 'unknown'}" for n in [*crossing, reference])
    note = (f"marked{OTHER_HOST_MARK}: the Δ vs {reference!r} of {', '.join(crossing)} compares "
            f"runs of different host classes ({described}); training and a checkpoint's "
            "actions follow the CPU's kernels, so such a Δ mixes the switch with the host: run "
            "both rows on one host class (`perturbation-suite runs` lists each run's)")
    return crossing, [note]


def missing_reference_note(missing: list[str]) -> list[str]:
    """One short line for the reference rows the table lacks (`default`, `blind`), or none."""
    what = {
        DEFAULT_ROW: f"no run named {DEFAULT_ROW!r} (the Δ columns are empty)",
        BLIND_ROW: f"no run named {BLIND_ROW!r} (no vs blind columns)",
    }
    parts = [what[name] for name in missing if name in what]
    return [f"does not apply here: {'; '.join(parts)}"] if parts else []


def section_notes(
    deltas: pd.DataFrame,
    cells: pd.DataFrame,
    seed_cells: pd.DataFrame,
    has_blind: bool,
    near_blind: list[str],
    versus: str = "the default",
    blind_deltas: pd.DataFrame | None = None,
    reference: str | None = None,
) -> dict[str, list[str]]:
    """The notes printed under the main section (≈ blind, multiplicity, seed flags, power) and
    the clean section; `versus` names the row the Δ columns compare with. Power statements with
    no detectable difference (`none`) are folded into one short line per section."""
    power = [
        _power_note(deltas, cells, seed_cells, group, column, versus)
        for group, column in (("in_domain", AVERAGE), ("perturbed", TOTAL), ("clean", TOTAL))
    ]
    blind = [_near_blind_note(near_blind)] if has_blind else []
    blind_frame = blind_deltas if blind_deltas is not None else pd.DataFrame()
    tests = multiplicity_note(deltas, blind_frame, versus)
    tests += seed_flag_note(deltas, seed_cells, reference, versus)
    return {
        "perturbed": blind + tests + _power_lines(power[:2], versus),
        "clean": _power_lines(power[2:], versus),
    }


def multiplicity_note(deltas: pd.DataFrame, blind: pd.DataFrame, versus: str) -> list[str]:
    """The families the table corrects over, with their sizes (none without a test)."""
    mine, theirs = family_sizes(deltas), family_sizes(blind)
    if not mine.get("headline") and not theirs.get("headline"):
        return []
    text = (
        f"multiplicity: `*` marks an adjusted p < {stats.ALPHA}, printed as p_adj beside the raw "
        f"p: Holm over the {mine.get('headline', 0)} Δ vs {versus} in In-domain avg and Total "
        "(the table's headline family)"
    )
    if theirs.get("headline"):
        text += f", and over the {theirs['headline']} vs blind in the same columns"
    cells = mine.get("cells", 0) + theirs.get("cells", 0)
    if cells:
        text += (
            "; every other Δ (tasks, categories, clean arm: ablation_table.csv, columns family "
            "and p_adjusted) by Benjamini–Hochberg over its reference's cells"
        )
    return [text]


def seed_flag_note(
    deltas: pd.DataFrame, seed_cells: pd.DataFrame, reference: str | None, versus: str
) -> list[str]:
    """Which rows are compared with a reference of other training seeds (the `‡` of their Δ)."""
    if deltas.empty or "seed_flag" not in deltas or reference is None:
        return []
    flagged = deltas[deltas["seed_flag"].fillna("") != ""].drop_duplicates("name")
    if flagged.empty:
        return []
    known = seed_cells[seed_cells["seed"].map(lambda v: not no_seed(v))]
    seeds = {name: seed_range(set(part["seed"])) for name, part in known.groupby("name")}
    rows = "; ".join(
        f"{name} ({seeds.get(name, '?')}{', ' + flag if flag == SEEDS_LACKED else ''})"
        for name, flag in zip(flagged["name"], flagged["seed_flag"], strict=True)
    )
    return [
        f"‡ training seeds not those of {versus} ({seeds.get(reference, '?')}): {rows}. Welch's "
        "test needs no pairing by seed, but a difference between seed sets enters these Δ (the "
        "replication page of `table --seeds A --replicate B` tests each row's seed sets against "
        "each other)"
    ]


def _power_lines(notes: list[str | _NoPower], versus: str) -> list[str]:
    """The full statements, then one line for every column where no difference reaches power."""
    lines = [n for n in notes if isinstance(n, str)]
    void = [n for n in notes if isinstance(n, _NoPower)]
    if void:
        where = "; ".join(f"{n.label} {n.at}" for n in void)
        lines.append(
            f"power: none (no difference vs {versus} reaches {100 * POWER:.0f} % power at "
            f"α = {stats.ALPHA}): {where}"
        )
    return lines


@dataclass(frozen=True)
class _NoPower:
    """A column where no difference is detectable: its label and the sample size it has."""

    label: str
    at: str
    """`at n = 4 valid episodes per run`."""


def seed_note(rows: pd.DataFrame) -> str:
    """The note on top: how many training seeds each row has, and what that means for the
    intervals and tests."""
    single = rows[rows["n_runs"] < 2]
    if len(single) == len(rows):
        return (
            "one training seed per row: seed variance is not estimated. Cells carry the Wilson "
            "interval over episodes, and every Δ and vs blind test is a comparison of "
            "checkpoints (paired exact McNemar over matched episodes), not of configurations; "
            "train several seeds (`seeds:` in the grid) to compare configurations"
        )
    counts = "; ".join(f"{n} {k} ({'no seed' if s == '-' else s})" for n, k, s in zip(
        rows["name"], rows["n_runs"], rows["seeds"], strict=True))  # fmt: skip
    text = (
        f"training seeds per row: {counts}. A row with ≥ 2 seeds shows the mean of its per-seed "
        "rates with a Student-t interval (s=k), and its Δ is Welch's t-test over per-seed rates "
        "(s=kvk)"
    )
    if len(single):
        text += (
            f"; seed variance is not estimated for {', '.join(single['name'])} (one run each): "
            "their cells carry the Wilson interval over episodes and their Δ (marked ckpt) compare "
            "checkpoints (paired exact McNemar)"
        )
    return text


def _near_blind_note(near_blind: list[str]) -> str:
    """The note under the table that lists the rows marked ≈ blind."""
    if not near_blind:
        return (
            f"every row compared with the {BLIND_ROW!r} control is significantly above it "
            "in-domain (Holm-adjusted p < 0.05, Δ > 0)"
        )
    return (
        f"marked{NEAR_BLIND_MARK}: in-domain success not significantly above the {BLIND_ROW!r} "
        f"control (vs blind (in-domain): adjusted p ≥ 0.05 or Δ ≤ 0), i.e. not shown to use the "
        "images: "
        + ", ".join(near_blind)
    )


# -- power ---------------------------------------------------------------------------------------


def _pp(d: float) -> str:
    """A detectable difference in percentage points (`±12.3 pp`), `none` when none reaches the
    power (or only one beyond 100 points, more than a rate can move), `undefined` without
    pairs."""
    if np.isnan(d):
        return "undefined"
    if np.isfinite(d) and d > 1:
        return "none (> 100 pp)"
    return f"±{100 * d:.1f} pp" if np.isfinite(d) else "none"


def _at(values: tuple[float, float], n: tuple[float, float], unit: str, per: str = "run") -> str:
    """`±x pp at n = N <unit> per <per>`, with the smallest n when it differs from the median."""
    (d_median, d_smallest), (median, smallest) = values, n
    if smallest == median:
        return f"{_pp(d_median)} at n = {median:g} {unit} per {per}"
    return (
        f"{_pp(d_median)} at the median n = {median:g} {unit} per {per} "
        f"({_pp(d_smallest)} at the smallest, n = {smallest:g})"
    )


def _power_note(
    deltas: pd.DataFrame,
    cells: pd.DataFrame,
    seed_cells: pd.DataFrame,
    group: str,
    column: str,
    versus: str = "the default",
) -> str | _NoPower:
    """One sentence: the smallest difference vs the reference row (`versus`) this column detects
    (alpha ALPHA two-sided, power POWER) and what it rests on: the between-seed SD when rows have
    >= 2 seeds there, else the paired discordance between checkpoints."""
    label = column_label(group, column)
    c = cells[(cells["group"] == group) & (cells["column"] == column)]
    seeded = c[c["n_seeds"] >= 2]
    if len(seeded):
        return _seed_power_note(deltas, seeded, seed_cells, group, column, label, versus)
    return _checkpoint_power_note(deltas, cells, group, column, label, versus)


def _seed_power_note(
    deltas: pd.DataFrame,
    seeded: pd.DataFrame,
    seed_cells: pd.DataFrame,
    group: str,
    column: str,
    label: str,
    versus: str = "the default",
) -> str:
    """The power of the seed-level test: Welch's test at each row's own and the reference's
    between-seed SD (the `detectable` of the comparison frame), as a median and a range over the
    rows; without a reference row of >= 2 seeds, Welch's at the pooled between-seed SD of the
    rows with >= 2 seeds, for their median (and smallest) seed count."""
    runs = seed_cells[(seed_cells["group"] == group) & (seed_cells["column"] == column)
                      & (seed_cells["n_valid"] > 0)]  # fmt: skip
    episodes = f"a median {float(np.median(runs['n_valid'])):g} valid episodes per seed"
    head = (f"power, {label}: the smallest difference vs {versus} that Welch's test detects "
            f"with {100 * POWER:.0f} % power (α = {stats.ALPHA} two-sided, before correction)")
    rows = _welch_rows(deltas, group, column)
    if len(rows):
        d = rows["detectable"].to_numpy(dtype=float)
        low, high = rows.iloc[int(np.argmin(d))], rows.iloc[int(np.argmax(d))]
        spread = "" if len(rows) == 1 else (
            f" ({_pp(low['detectable'])} for {low['name']} to {_pp(high['detectable'])} for "
            f"{high['name']})")  # fmt: skip
        return (
            f"{head}, at each row's own and {versus}'s between-seed SD: {_pp(float(np.median(d)))}"
            f" median over {len(rows)} row(s){spread}, at {episodes}; per row: `detectable` in "
            "ablation_table.csv. The SDs are sample SDs, themselves uncertain with few seeds"
        )
    return _pooled_power_note(seeded, head, episodes)


def _welch_rows(deltas: pd.DataFrame, group: str, column: str) -> pd.DataFrame:
    """The Welch comparisons of one column with a finite detectable difference."""
    if deltas.empty or "detectable" not in deltas:
        return pd.DataFrame(columns=["name", "detectable"])
    d = deltas[(deltas["group"] == group) & (deltas["column"] == column)
               & (deltas["test"] == WELCH)]  # fmt: skip
    return d[np.isfinite(d["detectable"].astype(float))]


def _pooled_power_note(seeded: pd.DataFrame, head: str, episodes: str) -> str:
    """Welch's detectable difference at the pooled between-seed SD (no reference to test with)."""
    dof = float((seeded["n_seeds"] - 1).sum())
    pooled_sd = float(np.sqrt(((seeded["n_seeds"] - 1) * seeded["seed_sd"] ** 2).sum() / dof))
    if pooled_sd == 0:
        return (
            f"{head.split(':')[0]}: undefined: every row's seeds agree exactly (pooled "
            "between-seed SD 0), so the seed-level test has no variance to measure against"
        )
    k = (float(np.median(seeded["n_seeds"])), float(seeded["n_seeds"].min()))
    d = [welch_detectable_difference(pooled_sd, n, pooled_sd, n, stats.ALPHA, POWER) for n in k]
    return (
        f"{head}, at the pooled between-seed SD {100 * pooled_sd:.1f} pp ({len(seeded)} row(s) "
        f"with ≥ 2 seeds, {dof:g} degrees of freedom) on both sides: "
        f"{_at((d[0], d[1]), k, 'seeds', 'row')}, at {episodes}"
    )


def _checkpoint_power_note(
    deltas: pd.DataFrame,
    cells: pd.DataFrame,
    group: str,
    column: str,
    label: str,
    versus: str = "the default",
) -> str | _NoPower:
    """The power of the paired comparison of checkpoints (one seed per row): Connor's McNemar
    approximation at the observed (or worst-case) discordance; `_NoPower` when no difference is
    detectable at the median sample size."""
    inputs = _power_inputs(deltas, cells, group, column)
    if inputs is None:
        return f"power, {label}: no valid episodes, nothing to detect"
    median, smallest = float(np.median(inputs.n)), float(inputs.n.min())
    d_median, d_smallest = stats.detectable_paired_difference(
        [median, smallest], inputs.discordance, stats.ALPHA, POWER
    )
    if np.isinf(d_median):
        return _NoPower(label, f"at {'' if smallest == median else 'the median '}n = {median:g} "
                        f"{inputs.unit} per run")  # fmt: skip
    at = _at((d_median, d_smallest), (median, smallest), inputs.unit)
    text = (
        f"power, {label}: the smallest paired difference between checkpoints vs {versus} "
        f"(one seed: seed variance not estimated) detectable with {100 * POWER:.0f} % power "
        f"(α = {stats.ALPHA} two-sided, McNemar; Connor 1987 normal approximation) is {at}, with "
        f"{inputs.basis}"
    )
    if np.isinf(d_smallest):  # the smallest n is the first to run out of power
        text += "; none: at that n the difference needed exceeds ψ, the most a difference can be"
    return text


@dataclass(frozen=True)
class _PowerInputs:
    """What a checkpoint power statement rests on: sample sizes per run, the discordance and
    their source."""

    n: np.ndarray
    """Matched pairs (or, without pairs, valid episodes) per row."""
    discordance: float
    """psi: the share of discordant pairs, observed or assumed."""
    unit: str
    """What n counts, for the sentence."""
    basis: str
    """Where psi comes from, for the sentence."""


def _power_inputs(
    deltas: pd.DataFrame, cells: pd.DataFrame, group: str, column: str
) -> _PowerInputs | None:
    """The inputs of the checkpoint power statement of one column; None when no row has a valid
    episode there.

    With matched pairs vs the default, n is each row's pair count and psi the pooled share of
    discordant pairs; without pairs (or without discordance), n is each row's valid episodes and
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
