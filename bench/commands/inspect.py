"""`perturbation-suite inspect`: replay stored episodes as rerun recordings (one .rrd each)."""

from __future__ import annotations

import argparse

from bench.commands import NO_BAR_HELP, add_progress_option


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inspect",
        help="replay stored episodes of a run as rerun recordings",
        description="Re-simulate episodes of a run from their stored variant, seed, policy and "
        "replan interval, write one rerun recording per episode to "
        "OUT/<run name>/<variant>__<arm>.rrd, and check that each replay reproduces the stored "
        "outcome. Exits 1 when one does not (MISMATCH lines), after writing every recording.",
    )
    parser.add_argument("--results", default="results", help="results directory (store.sqlite)")
    parser.add_argument(
        "--run",
        default=None,
        help="run id, id prefix or name (default: the latest updated run); a name several runs "
        "share gives the newest of them, as `table` does, and lists the others",
    )
    which = parser.add_mutually_exclusive_group()
    which.add_argument(
        "--failures", action="store_true", help="only episodes stored as failures (not errors)"
    )
    which.add_argument(
        "--variant",
        dest="variants",
        action="extend",
        nargs="+",
        default=[],
        metavar="ID",
        help="only these variant ids, e.g. PickCube-v1/camera/L3/000 (repeatable)",
    )
    parser.add_argument("--arm", choices=("perturbed", "clean"), help="only this arm")
    parser.add_argument("--limit", type=int, default=None, help="at most N episodes")
    parser.add_argument("-o", "--out", required=True, help="output directory for the .rrd files")
    parser.add_argument(
        "--spawn", action="store_true", help="open the recordings in a rerun viewer if possible"
    )
    add_progress_option(parser, NO_BAR_HELP)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from bench.inspection.recorder import InspectArgs, inspect_episodes

    report = inspect_episodes(
        InspectArgs(
            results=Path(args.results),
            out=Path(args.out),
            run=args.run,
            failures=args.failures,
            variants=args.variants,
            arm=args.arm,
            limit=args.limit,
            spawn=args.spawn,
        )
    )
    return 1 if report.mismatches else 0
