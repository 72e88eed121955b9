"""`perturbation-suite analyze`: the state analyses of trained checkpoints side by side."""

from __future__ import annotations

import argparse

from bench.commands import add_progress_option, progress
from bench.core.vocabulary import REPLAN


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in _names(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "analyze",
        help="state analyses: future-behaviour neighbours, invariance, state-noise intervention",
        description="For trained checkpoints side by side: nearest state neighbours and the "
        "cosine of their future end-effector trajectories (with random baselines); the state "
        "distance between clean and re-rendered / corrupted views of one simulator state, "
        "normalised by the between-scene distance, beside the stored success change; and "
        "closed-loop success with Gaussian noise added to Z_t. Writes "
        "OUT/state_analyses.{md,csv}, OUT/state_noise_episodes.csv and OUT/state_*.png.",
    )
    parser.add_argument(
        "--policies", required=True, type=_names, help="checkpoint directories, comma-separated"
    )
    parser.add_argument("--data", required=True, help="dataset directory (neighbour samples)")
    parser.add_argument("--suite", required=True, help="suite YAML (invariance, noise variants)")
    parser.add_argument(
        "--analyses",
        type=_names,
        default=["neighbours", "invariance", "noise"],
        help="comma-separated subset of neighbours,invariance,noise (default: all)",
    )
    parser.add_argument("--samples", type=int, default=256, help="neighbour samples")
    parser.add_argument(
        "--variants-per-category",
        type=int,
        default=4,
        help="noise intervention: variants per category and in-domain",
    )
    parser.add_argument(
        "--scenes", type=int, default=4, help="invariance: in-domain scenes per task (>= 2)"
    )
    parser.add_argument(
        "--warmup-steps", type=int, default=8, help="invariance: expert steps before rendering"
    )
    parser.add_argument(
        "--doses",
        type=_floats,
        default=(0.0, 0.25, 0.5, 1.0),
        help="noise doses in units of the state RMS (default 0,0.25,0.5,1)",
    )
    parser.add_argument("--replan", type=int, default=REPLAN, help="actions executed per chunk")
    parser.add_argument(
        "--results",
        default="results",
        help="results store to read the success change per category from (default results/)",
    )
    parser.add_argument("--out", default="results/analyses", help="output directory")
    parser.add_argument("--json", action="store_true", help="print the table as JSON records")
    add_progress_option(
        parser, "no per-scene and per-variant progress lines (the results still print)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from bench.analysis.analyze import AnalyzeArgs, analyze

    df = analyze(
        AnalyzeArgs(
            policies=[Path(p) for p in args.policies],
            data=Path(args.data),
            suite=Path(args.suite),
            out=Path(args.out),
            analyses=tuple(args.analyses),
            samples=args.samples,
            variants_per_category=args.variants_per_category,
            scenes=args.scenes,
            warmup_steps=args.warmup_steps,
            doses=tuple(args.doses),
            replan=args.replan,
            results=Path(args.results),
            # With --json, stdout carries only the JSON document.
            echo=(lambda line: print(line, file=sys.stderr)) if args.json else print,
            progress=progress(args),
        )
    )
    if args.json:
        records = json.loads(df.to_json(orient="records"))
        print(json.dumps(records, indent=1))
    return 0
