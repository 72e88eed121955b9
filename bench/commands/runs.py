"""`perturbation-suite runs --results DIR [--json]`: the runs a results store holds."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "runs",
        help="list the runs of a results store (row, seed, status, episodes, success)",
        description="One line per run of the store: row, training seed, run id, the commit "
        "that evaluated it, status, episodes, errors, success in-domain and Total (every "
        "perturbed variant; over the episodes without error), the host classes its policy was "
        "trained and its episodes evaluated on (CPU, kernel-selecting instruction set, numeric "
        "mode, threads, torch/MKL/oneDNN versions; `unknown` for runs stored before hosts "
        "were) and when it was created, oldest first. --json prints them as a JSON list, each "
        "host class in full.",
    )
    parser.add_argument("--results", default="results", help="results directory (store.sqlite)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of the runs")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from bench.report.runs import list_runs, runs_table

    runs = list_runs(args.results)
    print(json.dumps(runs, indent=1) if args.json else runs_table(runs))
    return 0
