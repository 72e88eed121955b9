"""`perturbation-suite table`: the ablation table of the results store (md, csv, tex, plots)."""

from __future__ import annotations

import argparse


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
        "OUT/ablation_{categories,levels,forest}.png.",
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
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.report.output import make_table

    report = make_table(args.results, args.out, args.reference, args.suite_hash)
    print("\n".join(report.summary_lines()))
    return 0
