"""The replication check: one grid's table on two disjoint sets of training seeds, side by side.

The headline is the table of both seed sets pooled (`bench.report.output.make_replication`
writes it first); the split is its check. A seed-level claim of the table ("this row is above
the default", a star) is a claim about the configuration, so a second set of seeds of the same
grid should not contradict it. The check compares every Δ the tables show (against the
`default` row and against the `blind` control, in-domain and perturbed columns) between the two
tables, a star being the table's own (its p adjusted for multiplicity within its family,
`bench.report.comparisons`):

- `opposite stars`: starred in both, with opposite signs: the tables contradict each other;
- `sign differs`: starred in one, and the other's Δ is zero or of the other sign;
- otherwise the two agree (`both starred`, `starred in A`, `starred in B`, `neither starred`).

The replication holds when no cell is `opposite stars` or `sign differs`. A Δ that is starred in
one table only is not a failure: with three seeds a row has little power (the power note of each
table says how little), so a real effect is often starred in one seed set and not the other.

Beside it, every row against itself: its seeds of set A against its seeds of set B (Welch, in
In-domain avg and Total, Holm over the rows), the seed-set effect that enters any Δ between rows
of different seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bench.core import stats
from bench.core.files import atomic_write_text
from bench.report.comparisons import HEADLINE
from bench.report.inference import holm
from bench.report.markdown import markdown_table
from bench.report.table_model import AblationTable, column_label

COMPARED_GROUPS = ("in_domain", "perturbed")
FAILURES = ("opposite stars", "sign differs")
KEYS = ["reference", "name", "group", "column"]


@dataclass
class Replication:
    """Every compared Δ of the two tables: reference, name, group, column, then delta, p_value,
    p_adjusted, significant (the table's star: p_adjusted < α), test and n_seeds for table A
    (`_a`) and table B (`_b`), and `verdict`; and each row's seed sets against each other."""

    seeds_a: tuple[int, ...]
    seeds_b: tuple[int, ...]
    cells: pd.DataFrame
    self_tests: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Per row and headline column: mean of set A, mean of set B, Welch's Δ (B − A), p and
    Holm's p over the rows (`self_comparison`)."""

    @property
    def failures(self) -> pd.DataFrame:
        """The cells where the two seed sets disagree (FAILURES)."""
        return self.cells[self.cells["verdict"].isin(FAILURES)]

    @property
    def holds(self) -> bool:
        return self.failures.empty

    def summary(self) -> str:
        c = self.cells
        starred_a, starred_b = int(c["significant_a"].sum()), int(c["significant_b"].sum())
        both = int((c["significant_a"] & c["significant_b"]).sum())
        head = (
            f"replication seeds {_seeds(self.seeds_a)} vs {_seeds(self.seeds_b)}: {len(c)} Δ "
            f"compared, {starred_a} starred with seeds {_seeds(self.seeds_a)}, {starred_b} with "
            f"seeds {_seeds(self.seeds_b)}, {both} in both"
        )
        if self.holds:
            return head + (
                "; holds (no Δ starred in opposite directions, every starred Δ has the same sign "
                "in the other seed set)"
            )
        return head + f"; FAILS in {len(self.failures)} cell(s)"


def compare_tables(
    a: AblationTable, b: AblationTable, seeds_a: tuple[int, ...], seeds_b: tuple[int, ...]
) -> Replication:
    """The cell-by-cell comparison of two tables of the same suite (see the module docstring)."""
    if a.suite_hash != b.suite_hash:
        raise ValueError(f"tables of different suites: {a.suite_hash} vs {b.suite_hash}")
    merged = _deltas_of(a).merge(_deltas_of(b), on=KEYS, how="inner", suffixes=("_a", "_b"))
    merged["verdict"] = [_verdict(r) for r in merged.itertuples(index=False)]
    return Replication(seeds_a, seeds_b, merged.reset_index(drop=True), self_comparison(a, b))


def _deltas_of(table: AblationTable) -> pd.DataFrame:
    keep = ["name", "group", "column", "delta", "p_value", "p_adjusted", "significant", "test",
            "n_seeds"]  # fmt: skip
    parts = []
    for reference, deltas in ((table.default_name, table.deltas),
                              (table.blind_name, table.blind_deltas)):  # fmt: skip
        if reference is None or deltas.empty:
            continue
        part = deltas[deltas["group"].isin(COMPARED_GROUPS)].copy()
        part["significant"] = part["significant_adjusted"]  # the star the table prints
        part = part[keep]
        part.insert(0, "reference", reference)
        parts.append(part)
    if not parts:
        return pd.DataFrame(columns=["reference", *keep])
    return pd.concat(parts, ignore_index=True)


def self_comparison(a: AblationTable, b: AblationTable) -> pd.DataFrame:
    """Every row with >= 2 seeds in both tables against itself: its per-seed rates of set A
    against those of set B in the headline columns (Welch, Δ = B − A, Holm over the lines)."""
    lines = []
    for name in [n for n in a.rows["name"] if n in set(b.rows["name"])]:
        for group, column in HEADLINE:
            rates = [_rates(t.seed_cells, name, group, column) for t in (a, b)]
            if min(len(r) for r in rates) < 2:
                continue
            ra, rb = rates
            test = stats.welch_test(rb.mean(), rb.std(ddof=1), len(rb), ra.mean(), ra.std(ddof=1),
                                    len(ra))  # fmt: skip
            lines.append({
                "name": name, "group": group, "column": column, "mean_a": ra.mean(),
                "mean_b": rb.mean(), "delta": float(test.delta), "p_value": float(test.p_value),
                "n_a": len(ra), "n_b": len(rb),
            })  # fmt: skip
    out = pd.DataFrame(lines)
    if not out.empty:
        out["p_adjusted"] = holm(out["p_value"].to_numpy())
    return out


def _rates(seed_cells: pd.DataFrame, name: str, group: str, column: str) -> np.ndarray:
    c = seed_cells
    mask = (c["name"] == name) & (c["group"] == group) & (c["column"] == column)
    mask &= c["n_valid"] > 0
    return c.loc[mask, "rate"].to_numpy(dtype=float)


def _verdict(row: object) -> str:
    sig_a, sig_b = bool(row.significant_a), bool(row.significant_b)  # type: ignore[attr-defined]
    sign_a, sign_b = np.sign(row.delta_a), np.sign(row.delta_b)  # type: ignore[attr-defined]
    if sig_a and sig_b:
        return "opposite stars" if sign_a != sign_b else "both starred"
    if sig_a or sig_b:
        starred, other = (sign_a, sign_b) if sig_a else (sign_b, sign_a)
        if other != starred:
            return "sign differs"
        return "starred in A" if sig_a else "starred in B"
    return "neither starred"


def _seeds(seeds: tuple[int, ...]) -> str:
    return ",".join(map(str, seeds))


def _delta_text(delta: float, p: float, adjusted: float, significant: bool, n_seeds: int) -> str:
    if delta != delta:
        return "—"
    star = "*" if significant else ""
    p_text = "" if p != p else f" p={p:.2g}"
    p_text += "" if adjusted != adjusted else f" p_adj={adjusted:.2g}"
    return f"{100 * delta:+.1f}{star}{p_text} s={n_seeds}"


def _delta_texts(cells: pd.DataFrame, side: str) -> list[str]:
    names = ("delta", "p_value", "p_adjusted", "significant", "n_seeds")
    columns = [f"{name}_{side}" for name in names]
    return [_delta_text(*values) for values in cells[columns].itertuples(index=False)]


def replication_frame(rep: Replication) -> pd.DataFrame:
    """The comparison as display text, one line per compared Δ."""
    c = rep.cells
    a, b = f"Δ seeds {_seeds(rep.seeds_a)}", f"Δ seeds {_seeds(rep.seeds_b)}"
    return pd.DataFrame(
        {
            "vs": c["reference"],
            "Row": c["name"],
            "Group": c["group"].map({"in_domain": "in-domain", "perturbed": "perturbed"}),
            "Column": c["column"],
            a: _delta_texts(c, "a"),
            b: _delta_texts(c, "b"),
            "Verdict": c["verdict"],
        }
    )


def self_frame(rep: Replication) -> pd.DataFrame:
    """The rows against themselves as display text."""
    t = rep.self_tests
    a, b = _seeds(rep.seeds_a), _seeds(rep.seeds_b)
    return pd.DataFrame({
        "Row": t["name"],
        "Column": [column_label(g, c) for g, c in zip(t["group"], t["column"], strict=True)],
        f"seeds {a}": [f"{100 * v:.1f} s={n}" for v, n in zip(t["mean_a"], t["n_a"], strict=True)],
        f"seeds {b}": [f"{100 * v:.1f} s={n}" for v, n in zip(t["mean_b"], t["n_b"], strict=True)],
        "Δ (B − A)": [_delta_text(d, p, q, q < stats.ALPHA, n) for d, p, q, n in
                      zip(t["delta"], t["p_value"], t["p_adjusted"], t["n_b"], strict=True)],
    })  # fmt: skip


REPLICATION_LEGEND = (
    "Each Δ is the table's own (Welch over per-seed rates with >= 2 seeds a side; one run "
    "against seeds; else the checkpoints' McNemar test), in points, p raw and p_adj corrected "
    "within the table's family, `*` at p_adj < 0.05 (the star the table prints). A cell fails "
    "when it is starred in both seed sets in opposite directions (`opposite stars`) or starred "
    "in one and of the other sign, or zero, in the other (`sign differs`). The headline is the "
    "table of both sets pooled; this page is its check."
)


def write_replication(rep: Replication, out_dir: Path) -> list[Path]:
    """OUT/ablation_replication.md (summary, legend, each row against itself, every compared Δ)
    and .csv (the cells)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, csv = out_dir / "ablation_replication.md", out_dir / "ablation_replication.csv"
    lines = [f"# Replication: training seeds {_seeds(rep.seeds_a)} vs {_seeds(rep.seeds_b)}", "",
             rep.summary() + ".", "", REPLICATION_LEGEND, ""]  # fmt: skip
    if not rep.self_tests.empty:
        lines += ["## Each row against itself", "",
                  f"A row's seeds {_seeds(rep.seeds_b)} against its seeds {_seeds(rep.seeds_a)} "
                  "(Welch over per-seed rates, Δ = B − A, p_adj: Holm over the lines): a "
                  "difference between seed sets, which enters every Δ between rows of different "
                  "seeds.", "", markdown_table(self_frame(rep)), ""]  # fmt: skip
    lines += ["## Every Δ in both seed sets", "", markdown_table(replication_frame(rep)), ""]
    atomic_write_text(md, "\n".join(lines))
    atomic_write_text(csv, rep.cells.to_csv(index=False))
    return [md, csv]
