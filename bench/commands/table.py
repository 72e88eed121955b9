"""`perturbation-suite table`: the ablation table of the results store (md, csv, tex, plots)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench.report.output import TableReport
    from bench.report.replication import Replication


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "table",
        help="ablation table of the results store (Markdown, CSV, LaTeX, PNG plots)",
        description="Success per in-domain task and perturbation category for every row "
        "(configuration) of one suite, with the training seed as the unit: a row of several "
        "seeds shows the mean of its per-seed rates with a Student-t interval and its Δ vs the "
        "`default` and `blind` rows is Welch's t-test over per-seed rates; a row of one run "
        "falls back to the Wilson interval and paired exact McNemar tests between checkpoints "
        "(the table says so). Also the matched clean control arm and plots. Writes "
        "OUT/ablation_table.{md,csv,tex}, OUT/ablation_seeds.csv and "
        "OUT/ablation_{categories,levels,forest}.png, and OUT/ablation_curves.png (each row's "
        "action and video loss per seed) where the runs' metrics.jsonl are found: in "
        "RESULTS/curves/ of a published folder or beside the checkpoints.",
    )
    parser.add_argument("--results", default="results", help="results directory (store.sqlite)")
    parser.add_argument("--out", default=None, help="output directory (default: --results)")
    parser.add_argument(
        "--reference",
        action="store_true",
        help="print the ARPS report's published LIBERO / LIBERO-Plus figures beside ours",
    )
    parser.add_argument(
        "--suite-hash",
        default=None,
        help="suite hash (or a prefix) to tabulate when the store holds several suites "
        "(default: the suite of the most recently updated run)",
    )
    parser.add_argument(
        "--seeds",
        default="",
        help="comma-separated training seeds: tabulate runs of these seeds only (and the "
        "untrained references), e.g. 0,1,2",
    )
    parser.add_argument(
        "--against",
        default="default",
        metavar="ROW",
        help="the row every Δ column compares with (default: `default`), e.g. the plain twin "
        "of an augmented row: `--against conv_bc` for `conv_bc_color`",
    )
    parser.add_argument(
        "--replicate",
        default="",
        help="comma-separated training seeds disjoint from --seeds: write the table of both "
        "sets pooled to OUT (the headline), each set's table to OUT/seeds_A/ and OUT/seeds_B/ "
        "(e.g. OUT/seeds_0_1_2/), and compare every Δ of the two in "
        "OUT/ablation_replication.{md,csv} (exit 1 when they disagree)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.commands.run import parse_seeds
    from bench.core.errors import UserError
    from bench.report.output import make_replication, make_table

    seeds = parse_seeds(args.seeds) if args.seeds else None
    if not args.replicate:
        report = make_table(args.results, args.out, args.reference, args.suite_hash, seeds,
                            args.against)  # fmt: skip
        print("\n".join(report.summary_lines()))
        print_curves(args.results, args.out)
        if args.reference and not report.written.verdicts:
            print(no_verdicts_note(report))
        return 0
    if seeds is None:
        raise UserError("--replicate: give the first seed set with --seeds, e.g. --seeds 0,1,2")
    if args.against != "default":
        raise UserError("--against: the replication check compares Δs vs the default only")
    report = make_replication(
        args.results, seeds, parse_seeds(args.replicate, "--replicate"), args.out, args.reference,
        args.suite_hash,
    )  # fmt: skip
    print(f"## seeds {args.seeds},{args.replicate} pooled (the headline)")
    print("\n".join(report.pooled.summary_lines()))
    print_curves(args.results, args.out)
    for label, part in ((args.seeds, report.first), (args.replicate, report.second)):
        print(f"## seeds {label}")
        print("\n".join(part.summary_lines()))
    if args.reference and not report.pooled.written.verdicts:
        print(no_verdicts_note(report.pooled))
    for line in replication_lines(report.replication):
        print(line)
    print("wrote " + ", ".join(map(str, report.written)))
    return 0 if report.replication.holds else 1


def print_curves(results: str, out: str | None) -> None:
    """Draws OUT/ablation_curves.png from the runs' metrics.jsonl, or says why there is none."""
    from bench.report.curves import write_curves

    path, what = write_curves(results, out)
    print(("wrote " if path else "note: ") + what)


def no_verdicts_note(report: TableReport) -> str:
    """Why `--reference` wrote no ablation_reference.{md,csv}: those files set the report's Δ of
    each ablation beside ours, both vs the row named `default`."""
    from bench.report.reference import published_row_name
    from bench.report.table_model import DEFAULT_ROW

    table = report.table
    head = (
        "note: --reference wrote no ablation_reference.{md,csv}: those files set the report's Δ "
        f"of each ablation beside ours, both vs the row named {DEFAULT_ROW!r}"
    )
    if table.default_name not in (None, DEFAULT_ROW):
        return f"{head}, and --against {table.default_name} compares with another row"
    names = list(dict.fromkeys(table.rows["name"]))
    matched = [name for name in names if published_row_name(name)]
    beside = (
        f"the report's figures for {', '.join(matched)} are beside ours in ablation_table.md"
        if matched
        else "none of them is named like a row of the report (default, teacher_none, "
        "states_16, ...: bench/report/reference.py), so the published columns are empty too"
    )
    return f"{head}, and this table has no such row (rows: {', '.join(names)}); {beside}"


def replication_lines(rep: Replication) -> list[str]:
    """The verdict and the failing cells, for the terminal."""
    lines = [rep.summary()]
    for _, cell in rep.failures.iterrows():
        lines.append(
            f"  {cell['verdict']}: {cell['name']} vs {cell['reference']}, {cell['group']} "
            f"{cell['column']}: {100 * cell['delta_a']:+.1f} vs {100 * cell['delta_b']:+.1f}"
        )
    return lines
