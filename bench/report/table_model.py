"""What the ablation table holds: `AblationTable` (tidy DataFrames) and the names of its rows,
groups and columns, shared by the builder (`bench.report.table`), its notes
(`bench.report.table_notes`), its rendering (`bench.report.table_frames`), its files and its
figures."""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

DEFAULT_ROW = "default"
BLIND_ROW = "blind"  # the image-free control: a policy not above it has not shown it sees
NEAR_BLIND_MARK = " (≈ blind)"
OTHER_HOST_MARK = " (other host)"  # its Δ compares trainings of two host classes
BLIND_COLUMNS = {"in_domain": "vs blind (in-domain)", "perturbed": "vs blind (Total)"}
GROUPS = ("in_domain", "perturbed", "clean")
AVERAGE, TOTAL = "average", "total"
PAIR_COLUMNS = ["n_pairs", "both", "only_run", "only_default"]  # matched-pair counts vs default
WELCH, SEEDS, MCNEMAR = "welch", "seeds", "mcnemar"
"""The test behind a Δ: seeds against seeds, one run against seeds, checkpoint against checkpoint
(`bench.report.comparisons`)."""


def column_label(group: str, column: str) -> str:
    """A column's name as the tables print it: `In-domain avg`, a task, `Total`, a category,
    with ` (clean)` on the clean arm."""
    if group == "in_domain":
        return "In-domain avg" if column == AVERAGE else column
    name = "Total" if column == TOTAL else column
    return f"{name} (clean)" if group == "clean" else name


@dataclass
class AblationTable:
    """Everything the table shows, as tidy DataFrames (rates are fractions in [0, 1]). A row is
    a configuration (a run name); its runs are its training seeds."""

    rows: pd.DataFrame
    """One line per row in display order: name, axis, n_runs, seeds (text), run_ids (text)."""
    runs: pd.DataFrame
    """One line per run used, rows in display order and seeds ascending inside a row: run_id,
    name, axis, seed, policy, config_hash, code_version, status, suite_hash, suite_path."""
    cells: pd.DataFrame
    """name, axis, group, column, n_episodes, n_errors, n_valid, n_success (summed over the
    row's seeds), n_seeds, seed_mean, seed_sd, pooled_rate, wilson_low, wilson_high, t_low,
    t_high, and what the cell shows: rate, ci_low, ci_high and interval (`t`: mean of >= 2
    per-seed rates with the Student-t interval; `wilson`: the pooled rate with the Wilson
    interval). group is `in_domain` (columns: tasks + `average`), `perturbed` or `clean`
    (columns: categories + `total`)."""
    deltas: pd.DataFrame
    """Per non-default row, group and column, against the default row: the Δ shown (test,
    delta, delta_ci_low, delta_ci_high, p_value, significant), the seed-level Welch test
    (n_seeds, n_seeds_reference, welch_*), and the episode-level pairs within training seeds
    (n_pairs, both, only_run, only_default, pair_delta, pair_ci_low, pair_ci_high,
    pair_p_value, pair_significant, pair_seeds); empty without a default row."""
    levels: pd.DataFrame
    """Perturbed-arm success per row, category and level (the cell columns)."""
    tasks: list[str]
    """In-domain tasks, sorted."""
    categories: list[str]
    """Perturbation categories present, in the report's order, then any others sorted."""
    suite_hash: str
    """The suite every run of the table was evaluated on."""
    default_name: str | None
    """The row every Δ column compares with: `default` when the store has that row (else None),
    or the row `build_table(against=...)` named."""
    notes: list[str] = field(default_factory=list)
    """Things the reader must know (seeds per row, runs superseded or left out, missing
    default row, ...), the section notes included."""
    blind_deltas: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Like `deltas`, against the row named `blind` for every other row, with `only_blind` in
    place of `only_default` (empty without a blind row)."""
    blind_name: str | None = None
    """`blind` when the store has that row, else None."""
    near_blind: list[str] = field(default_factory=list)
    """Names of the rows whose in-domain success is not significantly above the blind
    control's (a comparison exists, and p >= 0.05 or Δ <= 0)."""
    other_host: list[str] = field(default_factory=list)
    """Names of the rows whose Δ compares runs trained on different host classes (both known:
    bench/store_hosts.py); a run of unknown host is not guessed."""
    section_notes: dict[str, list[str]] = field(default_factory=dict)
    """Notes printed under one section: `perturbed` (the main table) or `clean`; the statements
    of power and the rows marked ≈ blind."""
    seed_cells: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The cells of every run (one training seed): run_id, name, axis, seed, group, column,
    counts, rate and its Wilson interval."""
    seed_levels: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Perturbed-arm success per run, category and level."""
    superseded: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Runs a newer run of the same row and seed replaced: run_id, name, seed, code_version,
    updated_at, superseded_by (each is also in `notes`)."""
    suite_name: str | None = None
    """The suite's name (from its file or path), or None when the store has no path."""

    def columns(self, group: str) -> list[str]:
        """Display columns of one group."""
        return [*self.tasks, AVERAGE] if group == "in_domain" else [*self.categories, TOTAL]

    @property
    def has_seeds(self) -> bool:
        """Whether any row has several runs (training seeds), so seed-level tests exist."""
        return bool((self.rows["n_runs"] >= 2).any())

    @property
    def suite_label(self) -> str:
        """`quick_push (a931d8ea66236fe1)`: the suite's name and hash (`suite <hash>` without a
        name), for titles."""
        if self.suite_name:
            return f"{self.suite_name} ({self.suite_hash})"
        return f"suite {self.suite_hash}"
