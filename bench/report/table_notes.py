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
from bench.report.table_model import (
    AVERAGE,
    BLIND_ROW,
    DEFAULT_ROW,
    NEAR_BLIND_MARK,
    OTHER_HOST_MARK,
    TOTAL,
    column_label,
)

POWER = 0.8  # the power of the detectable differences the table states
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
) -> dict[str, list[str]]:
    """The notes printed under the main section (≈ blind, power) and the clean section; `versus`
    names the row the Δ columns compare with. Power statements with no detectable difference
    (`none`) are folded into one short line per section."""
    power = [
        _power_note(deltas, cells, seed_cells, group, column, versus)
        for group, column in (("in_domain", AVERAGE), ("perturbed", TOTAL), ("clean", TOTAL))
    ]
    blind = [_near_blind_note(near_blind)] if has_blind else []
    return {
        "perturbed": blind + _power_lines(power[:2], versus),
        "clean": _power_lines(power[2:], versus),
    }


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
            "in-domain (p < 0.05, Δ > 0)"
        )
    return (
        f"marked{NEAR_BLIND_MARK}: in-domain success not significantly above the {BLIND_ROW!r} "
        f"control (vs blind (in-domain): p ≥ 0.05 or Δ ≤ 0), i.e. not shown to use the images: "
        + ", ".join(near_blind)
    )


# -- power ---------------------------------------------------------------------------------------


def _pp(d: float) -> str:
    """A detectable difference in percentage points (`±12.3 pp`), `none` when none reaches the
    power, `undefined` without pairs."""
    if np.isnan(d):
        return "undefined"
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
        return _seed_power_note(seeded, seed_cells, group, column, label, versus)
    return _checkpoint_power_note(deltas, cells, group, column, label, versus)


def _seed_power_note(
    seeded: pd.DataFrame,
    seed_cells: pd.DataFrame,
    group: str,
    column: str,
    label: str,
    versus: str = "the default",
) -> str:
    """The power of the seed-level test: a two-sample t-test on per-seed rates at the pooled
    between-seed SD of the rows with >= 2 seeds, for their median (and smallest) seed count."""
    dof = float((seeded["n_seeds"] - 1).sum())
    pooled_sd = float(np.sqrt(((seeded["n_seeds"] - 1) * seeded["seed_sd"] ** 2).sum() / dof))
    k = (float(np.median(seeded["n_seeds"])), float(seeded["n_seeds"].min()))
    runs = seed_cells[(seed_cells["group"] == group) & (seed_cells["column"] == column)
                      & (seed_cells["n_valid"] > 0)]  # fmt: skip
    episodes = float(np.median(runs["n_valid"]))
    basis = (
        f"the pooled between-seed SD {100 * pooled_sd:.1f} pp ({len(seeded)} row(s) with ≥ 2 "
        f"seeds, {dof:g} degrees of freedom) at a median {episodes:g} valid episodes per seed"
    )
    if pooled_sd == 0:
        return (
            f"power, {label}: undefined: every row's seeds agree exactly (pooled between-seed SD "
            "0), so the seed-level test has no variance to measure against"
        )
    d = stats.detectable_two_sample_difference(pooled_sd, np.array(k), stats.ALPHA, POWER)
    return (
        f"power, {label}: the smallest configuration-level difference vs {versus} detectable "
        f"with {100 * POWER:.0f} % power (α = {stats.ALPHA} two-sided, two-sample t-test on "
        f"per-seed rates, noncentral t) is {_at((d[0], d[1]), k, 'seeds', 'row')}, from {basis}"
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
