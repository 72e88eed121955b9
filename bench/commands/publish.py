"""`perturbation-suite publish`: a grid's results store made fit to commit, with its table."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "publish",
        help="copy a grid's episodes, table and provenance into a folder fit to commit",
        description="Copies the results store of a `perturbation-suite run` (a consistent "
        "snapshot, safe while the grid still writes) and its manifest into OUT, rewrites the "
        "machine's paths, writes OUT/PROVENANCE.md and OUT/provenance.json (command, commits, "
        "seeds and episodes per run, finished and missing evaluations, job wall times, the "
        "machine) and the ablation table and figures. `perturbation-suite table --results OUT` "
        "reproduces the table on a fresh clone without training anything. Checkpoints, "
        "demonstrations and logs are not copied.",
    )
    parser.add_argument("--results", required=True, help="the grid's results directory")
    parser.add_argument("--out", required=True, help="folder to write, e.g. results/NAME")
    parser.add_argument(
        "--work", default=None,
        help="the grid's work directory (default runs/ of the grid): adds the collection, "
        "teacher and training jobs' wall times",
    )  # fmt: skip
    parser.add_argument(
        "--command", default=None,
        help="the command that ran the grid, as recorded (default: rebuilt from the manifest)",
    )  # fmt: skip
    parser.add_argument("--note", default="", help="a paragraph for PROVENANCE.md")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.commands.table import print_curves
    from bench.report.output import make_table
    from bench.report.publish import publish

    published = publish(args.results, args.out, args.work, args.command, args.note)
    report = make_table(published.out, published.out)
    print("\n".join(report.summary_lines()))
    print_curves(published.out, published.out)
    print(
        f"published {published.runs} runs, {published.episodes} valid episodes "
        f"({published.evaluations_done} of {published.evaluations_planned} planned evaluations "
        f"finished) to {published.out}"
    )
    return 0
