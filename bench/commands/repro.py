"""`perturbation-suite repro-check` and `compare-artifacts`: is a training reproducible here, and
where does a reproduction of a grid part from the run it reproduces?"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.commands import add_progress_option


def register(subparsers: argparse._SubParsersAction) -> None:
    from bench.core.host import MODES
    from bench.repro.reference import REFERENCE_STEPS

    check = subparsers.add_parser(
        "repro-check",
        help="train a short reference job and compare its weight hash with the recorded ones",
        description="Trains the reference job (the `quick` ARPS default on synthetic windows, "
        "40 steps, seed 0; about half a minute on one core), hashes its weights and compares "
        "them with the hashes suites/reference/repro_check.json records for the numeric mode "
        "(native: the kernels the CPU selects; avx2: ATEN_CPU_CAPABILITY=avx2 MKL_CBWR=AVX2 "
        "ONEDNN_MAX_CPU_ISA=AVX2) on this host class and on others. Prints match or mismatch "
        "with the host class; a hash recorded for other training code is compared and said to be. "
        "Exit 0: match; 1: mismatch; 4: no hash recorded for this mode (--record writes one).",
    )
    check.add_argument("--mode", choices=tuple(MODES), default=None,
                       help="numeric mode to train in (default: the one this environment's "
                       "variables set, native without them)")  # fmt: skip
    check.add_argument("--threads", type=int, default=1,
                       help="torch threads (default 1, the grid's per-job share on 2 cores)")
    check.add_argument("--steps", type=int, default=REFERENCE_STEPS,
                       help=f"training steps (default {REFERENCE_STEPS}; the recorded hashes "
                       "are of that many, other counts compare with entries of their own)")
    check.add_argument("--record", action="store_true",
                       help="write this host class's hash for the mode into the record file")
    check.add_argument("--record-file", type=Path, default=None,
                       help="the record of hashes (default suites/reference/repro_check.json)")
    add_progress_option(check, "accepted for uniformity; the check prints its lines only")
    check.set_defaults(func=run_check)

    cmp = subparsers.add_parser(
        "compare-artifacts",
        help="name the first artefact where a reproduction of a grid differs from another run",
        description="Compares the content hashes (no paths) of a grid's artefacts (the "
        "demonstrations per episode, teacher weights, teacher cache, checkpoint weights) and "
        "the episodes of its results store between two runs of the grid, stage by stage, and "
        "names the first that differs. Each side is a published folder (provenance.json, "
        "store.sqlite), a grid's work folder (its jobs/ ledger; hashes an older record lacks "
        "are computed from the files still there) or a results folder; --results adds a "
        "results folder to a side given as a work folder. Exit 0: everything compared is the "
        "same; 1: something differs.",
    )
    cmp.add_argument("reproduction", type=Path, help="the reproduction's work (or results) folder")
    cmp.add_argument("reference", type=Path, help="the published folder (or another work folder)")
    cmp.add_argument("--results", type=Path, action="append", default=[],
                     help="the reproduction's results folder (store.sqlite), if apart")
    cmp.add_argument("--reference-results", type=Path, action="append", default=[],
                     help="the reference side's results folder, if apart")
    cmp.add_argument("--only", default="", help="comma-separated rows whose trainings and "
                     "evaluations to compare (default: all)")  # fmt: skip
    cmp.add_argument("--seeds", default="", help="comma-separated training seeds (default: all)")
    cmp.set_defaults(func=run_compare)


def run_check(args: argparse.Namespace) -> int:
    from bench.core.errors import UserError
    from bench.repro.check import (
        RECORD,
        code_hash,
        in_mode,
        judge,
        load_record,
        record,
        run_in_child,
    )
    from bench.repro.reference import train_reference

    for name in ("threads", "steps"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name} {getattr(args, name)}: expected at least 1")
    path = args.record_file or RECORD
    if args.mode is not None and not in_mode(args.mode):
        argv = ["--mode", args.mode, "--threads", str(args.threads), "--steps", str(args.steps),
                "--record-file", str(path)]  # fmt: skip
        return run_in_child(args.mode, argv + ["--record"] * args.record)
    result = train_reference(steps=args.steps, threads=args.threads)
    code = code_hash()
    verdict = judge(result, load_record(path), code)
    print("\n".join(verdict.lines()), flush=True)
    if args.record:
        print(f"recorded {result['weights']} for mode {verdict.mode} on host class "
              f"{result['host']['id']} in {record(result, code, path)}")  # fmt: skip
    return verdict.exit_code


def run_compare(args: argparse.Namespace) -> int:
    from bench.commands.run import parse_seeds
    from bench.repro.compare import Side, compare

    repro = Side.load(args.reproduction, *args.results)
    reference = Side.load(args.reference, *args.reference_results)
    rows = tuple(r.strip() for r in args.only.split(",") if r.strip())
    result = compare(repro, reference, rows, parse_seeds(args.seeds))
    print(f"reproduction: {repro.name}\nreference:    {reference.name}")
    print("\n".join(result.lines))
    if result.first is None:
        if result.compared:
            print("no difference in what both sides record")
        return 0
    print(f"first difference: {result.first}")
    return 1
