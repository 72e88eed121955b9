"""Writing the ablation table: Markdown, CSV and LaTeX files, the PNG figures, one command.

`make_table` (the `table` command) builds the table from the store (`bench.report.table`),
writes every file atomically and returns what it wrote; the figures come from
`bench.report.plots`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from bench.core.errors import UserError
from bench.core.files import atomic_write_text
from bench.report.findings import findings_lines, refresh_readme
from bench.report.markdown import markdown_table
from bench.report.plots import plot_categories, plot_forest, plot_levels
from bench.report.reference import (
    REFERENCE_LABEL,
)
from bench.report.replication import Replication, compare_tables, write_replication
from bench.report.spread import SPREAD_LEGEND, spread_frame
from bench.report.table import build_table
from bench.report.table_frames import (
    display_frame,
    main_frame,
    pairs_frame,
    reference_frame,
    seeds_frame,
    tidy_frame,
)
from bench.report.table_model import BLIND_COLUMNS, DEFAULT_ROW, AblationTable
from bench.report.verdicts import verdict_frame, verdict_markdown
from bench.store import Store

# -- writing -------------------------------------------------------------------------------------


_LATEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "Δ": r"$\Delta$",
    "—": "--",
    "–": "--",
    "≈": r"$\approx$",
    "≥": r"$\geq$",
    "≤": r"$\leq$",
    "±": r"$\pm$",
    "ψ": r"$\psi$",
    "α": r"$\alpha$",
    "‡": r"\ddag{}",
}


def _tex_escape(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in str(text))


def _latex(df: pd.DataFrame, caption: str, label: str, axis_rows: bool) -> str:
    """A booktabs table; with axis_rows, an `Axis` column becomes a group heading row per axis."""
    columns = [c for c in df.columns if not (axis_rows and c == "Axis")]
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\scriptsize",
        r"\begin{tabular}{l" + "c" * (len(columns) - 1) + "}",
        r"\toprule",
        " & ".join(_tex_escape(c) for c in columns) + r" \\",
        r"\midrule",
    ]
    previous = None
    for i, row in df.iterrows():
        if axis_rows and row["Axis"] != previous:
            if i:
                lines.append(r"\midrule")
            heading = _tex_escape(row["Axis"].replace("_", " "))
            lines.append(rf"\multicolumn{{{len(columns)}}}{{l}}{{\textit{{{heading}}}}} \\")
            previous = row["Axis"]
        lines.append(" & ".join(_tex_escape(row[c]) for c in columns) + r" \\")
    lines += [
        r"\bottomrule",
        r"\end{tabular}",
        rf"\caption{{{_tex_escape(caption)}}}",
        rf"\label{{{label}}}",
        r"\end{table}",
    ]
    return "\n".join(lines)


LEGEND = (
    "A row is a configuration; its runs are its training seeds, and the seed is the unit. "
    "Cells: success % [95 % interval] n=valid episodes, err=episodes that ended in an error "
    "(shown, not counted as failures). With s=k (k ≥ 2 training seeds) the cell is the mean of "
    "the k per-seed rates with a Student-t interval over them (k - 1 df); without s= (one seed)"
    " it is the pooled rate with the Wilson interval over its episodes, which measures one "
    "checkpoint, not the configuration (seeds that agree exactly give a t interval of zero "
    "width; the pooled Wilson interval is in the CSV beside it). In-domain avg pools a run's "
    "in-domain episodes; Total pools its perturbed episodes. Δ: difference vs the `default` "
    "row. With s=kvk (both rows with ≥ 2 seeds) it is the difference of the per-seed means with"
    " Welch's unequal-variance t-test [Welch 95 % interval, Welch–Satterthwaite df], because a "
    "seed is the independent replicate (Colas et al. 2018; episode-level tests understate the "
    "variance when seeds disagree); ‡ after it: the two rows' training seeds differ. With s=1vk"
    " (one run against k seeds) it is the run's rate minus the seeds' mean, the run taken as one"
    " more seed (t with k - 1 df at the seeds' SD times sqrt(1 + 1/k)): the difference of the "
    "two cells. Between two single runs (ckpt, or every row with one seed) it compares "
    "checkpoints: the paired difference over matched episodes (same variant, arm and episode "
    "seed, within one training seed) [Newcombe 95 % interval] with the exact McNemar p. p is "
    "the test's, p_adj the same corrected for multiplicity (Holm over the headline cells, "
    "In-domain avg and Total, of every row against one reference; Benjamini–Hochberg over every"
    " other cell, in the CSV), and * marks p_adj < 0.05. vs blind: the same comparison against "
    "the `blind` control (no images); (≈ blind) marks a row whose in-domain success is not "
    "significantly above it. Clean: the clean twin of every perturbed episode (matched control "
    "arm)."
)

PAIRS_LEGEND = (
    "Episode-level paired comparisons, kept beside the seed-level tests: each run is matched "
    "with the reference row's run of the same training seed (the seed pairs are listed as run "
    "seed v reference seed, - for a run without a seed; a row with one run is matched with the "
    "other row's first run when they share no seed), episodes matched on variant, arm and "
    "episode seed, counts summed over the seed pairs: paired Δ [Newcombe 95 % interval], exact "
    "McNemar p, n = matched pairs. These test checkpoints, not configurations: the stars of the "
    "main table come from the seed-level test wherever both rows have ≥ 2 seeds. Their p are "
    "not corrected for multiplicity and mark nothing: context for the tests above, not claims."
)


SHORT_LEGEND = (
    "Cells: success % [95 % interval] n=valid episodes; s=k: the mean of k training seeds; "
    "err=: errors (not failures). Δ: difference vs the `default` row (s=kvk: Welch over "
    "seeds, ‡ other seeds; s=1vk: one run against k seeds; ckpt: paired checkpoints), p raw, "
    "p_adj corrected for multiplicity (family under the table), * p_adj < 0.05; vs blind: the "
    'same against the image-free `blind` row. Legend: docs/orchestration.md, "The table\'s '
    'statistics".'
)
"""The legend the Markdown opens with (the LaTeX caption keeps LEGEND)."""

ADHOC_LEGEND = "Axis `adhoc`: a run of `eval`, not of a grid (`eval --axis` names another axis)."


def legend_for(table: AblationTable, legend: str = LEGEND) -> str:
    """LEGEND (or SHORT_LEGEND), naming the row the Δ columns compare with when it is not the
    default."""
    name = table.default_name
    if name is None or name == DEFAULT_ROW:
        return legend
    return legend.replace("Δ: difference vs the `default` row", f"Δ: difference vs the `{name}` "
                          "row (`--against`)")  # fmt: skip


def markdown_legend(table: AblationTable) -> str:
    """The Markdown's opening lines: SHORT_LEGEND, and what `adhoc` means when a row has it."""
    legend = legend_for(table, SHORT_LEGEND)
    if (table.rows["axis"] == "adhoc").any():
        legend += " " + ADHOC_LEGEND
    return legend


@dataclass
class WrittenTable:
    """Files written by write_table."""

    markdown: Path
    csv: Path
    latex: Path
    plots: list[Path]
    seeds_csv: Path | None = None
    """ablation_seeds.csv: every run's (training seed's) own cells."""
    verdicts: list[Path] | None = None
    """With --reference: ablation_reference.{md,csv}, our Δ beside the report's with verdicts."""


def write_table(
    table: AblationTable, out_dir: str | os.PathLike[str], reference: bool = False
) -> WrittenTable:
    """Writes `<out>/ablation_table.{md,csv,tex}`, `<out>/ablation_seeds.csv` (per run) and the
    PNG figures (per category, per level, forest of the Δ vs default); returns their paths.
    Notes that belong to a section (power, the rows marked ≈ blind) are printed under it and in
    the LaTeX caption, the others on top; with several seeds a row, the episode-level paired
    comparisons and the seed spread (`bench.report.spread`) follow the clean arm."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    main, clean = main_frame(table), display_frame(table, "clean")
    ref = reference_frame(table) if reference else None
    under = {section: table.section_notes.get(section, []) for section in ("perturbed", "clean")}
    general = [n for n in table.notes if not any(n in notes for notes in under.values())]
    legend = legend_for(table)
    md = [f"# Ablation table ({table.suite_label})", "", markdown_legend(table), ""]
    md += [f"> note: {n}" for n in general] + ([""] if general else [])
    md += ["## Success under perturbation", "", markdown_table(main), ""]
    md += [f"- {n}" for n in under["perturbed"]] + ([""] if under["perturbed"] else [])
    md += ["## Matched clean control arm", "", markdown_table(clean), ""]
    md += [f"- {n}" for n in under["clean"]] + ([""] if under["clean"] else [])
    if table.has_seeds:
        md += ["## Episode-level paired comparisons within training seeds", "", PAIRS_LEGEND, ""]
        md += [markdown_table(pairs_frame(table)), ""]
        spread = spread_frame(table)
        if not spread.empty:
            md += ["## Seed spread", "", SPREAD_LEGEND, "", markdown_table(spread), ""]
    tex = ["% requires \\usepackage{booktabs}"]
    tex.append(
        _latex(
            main,
            " ".join([f"Ablation table, {table.suite_label}. {legend}", *under["perturbed"]]),
            "tab:ablation",
            axis_rows=True,
        )
    )
    tex.append(
        _latex(
            clean,
            " ".join(
                [
                    "Matched clean control arm: the clean twin of every perturbed episode.",
                    *under["clean"],
                ]
            ),
            "tab:ablation-clean",
            axis_rows=True,
        )
    )
    if table.has_seeds:
        tex.append(_latex(pairs_frame(table), PAIRS_LEGEND, "tab:ablation-pairs", axis_rows=True))
    if ref is not None:
        title = f"Beside published figures — {REFERENCE_LABEL}"
        md += [
            f"## {title}",
            "",
            "Columns `published` are the ARPS report's LIBERO (in-domain "
            "average) and LIBERO-Plus figures; they are not measurements of this project.",
            "",
            markdown_table(ref),
            "",
        ]
        tex.append(
            _latex(
                ref,
                f"Ours beside the {REFERENCE_LABEL}.",
                "tab:ablation-published",
                axis_rows=False,
            )
        )
    paths = WrittenTable(
        out / "ablation_table.md",
        out / "ablation_table.csv",
        out / "ablation_table.tex",
        [],
        out / "ablation_seeds.csv",
    )
    atomic_write_text(paths.markdown, "\n".join(md))
    atomic_write_text(paths.latex, "\n\n".join(tex) + "\n")
    atomic_write_text(paths.csv, tidy_frame(table, reference).to_csv(index=False))
    atomic_write_text(paths.seeds_csv, seeds_frame(table).to_csv(index=False))
    if reference and table.default_name == DEFAULT_ROW:
        paths.verdicts = write_verdicts(table, out)
    paths.plots = [
        plot_categories(table, out / "ablation_categories.png"),
        plot_levels(table, out / "ablation_levels.png"),
        plot_forest(table, out / "ablation_forest.png"),
    ]
    return paths


def write_verdicts(table: AblationTable, out: Path) -> list[Path]:
    """`<out>/ablation_reference.{md,csv}`: every report row's Δ beside ours, with verdicts."""
    frame = verdict_frame(table)
    md, csv = out / "ablation_reference.md", out / "ablation_reference.csv"
    atomic_write_text(md, "\n".join(verdict_markdown(table, frame)))
    atomic_write_text(csv, frame.to_csv(index=False))
    return [md, csv]


@dataclass
class TableReport:
    """The table and the files written for it (what the `table` command reports)."""

    table: AblationTable
    written: WrittenTable
    reference: bool

    def summary_lines(self) -> list[str]:
        """A compact terminal summary: in-domain average, Total, their Δ, notes and files."""
        main = main_frame(self.table)
        keep = ["Axis", "Run", "In-domain avg", "Δ In-domain avg", BLIND_COLUMNS["in_domain"]]
        keep += ["Total", "Δ Total", BLIND_COLUMNS["perturbed"]]
        lines = markdown_table(main[[c for c in keep if c in main.columns]]).splitlines()
        if self.reference:
            ref = reference_frame(self.table)[
                ["Run", "Published row", "Total ours", "Total published"]
            ]
            lines += ["", f"Total beside the {REFERENCE_LABEL}:"]
            lines += markdown_table(ref).splitlines()
        lines += [f"note: {n}" for n in self.table.notes]
        w = self.written
        files = (w.markdown, w.csv, w.seeds_csv, w.latex, *(w.verdicts or []), *w.plots)
        lines += ["wrote " + ", ".join(str(p) for p in files if p is not None)]
        return lines


def make_table(
    results_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    reference: bool = False,
    suite_hash: str | None = None,
    seeds: tuple[int, ...] | None = None,
    against: str = DEFAULT_ROW,
) -> TableReport:
    """build_table + write_table over the store in results_dir (the `table` command); out_dir
    defaults to results_dir; `seeds` keeps those training seeds only; the Δ columns compare with
    the row `against`."""
    store = Store(results_dir, create=False)
    try:
        table = build_table(store, suite_hash=suite_hash, seeds=seeds, against=against)
    finally:
        store.close()  # the last connection checkpoints the WAL: no -wal / -shm left beside it
    written = write_table(table, out_dir if out_dir is not None else results_dir, reference)
    return TableReport(table, written, reference)


def seed_folder(seeds: tuple[int, ...]) -> str:
    """`seeds_0_1_2`: the folder of one seed set's table under a replication's OUT."""
    return "seeds_" + "_".join(map(str, seeds))


@dataclass
class ReplicationReport:
    """What `table --seeds A --replicate B` wrote: the pooled headline, each set, the check."""

    pooled: TableReport
    first: TableReport
    second: TableReport
    replication: Replication
    written: list[Path]


def make_replication(
    results_dir: str | os.PathLike[str],
    seeds: tuple[int, ...],
    replicate: tuple[int, ...],
    out_dir: str | os.PathLike[str] | None = None,
    reference: bool = False,
    suite_hash: str | None = None,
) -> ReplicationReport:
    """The table of both seed sets pooled, the headline (written to out_dir), the table of each
    set (out_dir/seeds_A/, out_dir/seeds_B/, e.g. seeds_0_1_2/) and their cell-by-cell
    comparison, the replication check (out_dir/ablation_replication.*)."""
    if set(seeds) & set(replicate):
        shared = ", ".join(map(str, sorted(set(seeds) & set(replicate))))
        raise UserError(f"--replicate: expected seeds disjoint from --seeds (both have {shared})")
    out = Path(out_dir if out_dir is not None else results_dir)
    pooled = make_table(results_dir, out, reference, suite_hash, (*seeds, *replicate))
    suite = pooled.table.suite_hash
    first = make_table(results_dir, out / seed_folder(seeds), reference, suite, seeds)
    second = make_table(results_dir, out / seed_folder(replicate), reference, suite, replicate)
    rep = compare_tables(first.table, second.table, seeds, replicate)
    written = write_replication(rep, out)
    if refresh_findings(pooled, rep, out, seeds, replicate):
        written.append(out / "README.md")
    return ReplicationReport(pooled, first, second, rep, written)


def refresh_findings(
    pooled: TableReport, rep: Replication, out: Path, seeds: tuple[int, ...],
    replicate: tuple[int, ...],
) -> bool:  # fmt: skip
    """Rewrites the generated findings section of OUT/README.md (`bench.report.findings`) when
    it has the markers; False when it has none."""
    listed = (",".join(map(str, seeds)), ",".join(map(str, replicate)))
    command = (f"perturbation-suite table --results <this folder> --seeds {listed[0]} "
               f"--replicate {listed[1]}") + (" --reference" if pooled.reference else "")
    with_verdicts = pooled.reference and pooled.table.default_name == DEFAULT_ROW
    verdicts = verdict_frame(pooled.table) if with_verdicts else None
    lines = findings_lines(pooled.table, rep, verdicts, command)
    return refresh_readme(out / "README.md", lines)
