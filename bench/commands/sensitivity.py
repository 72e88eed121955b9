"""`perturbation-suite sensitivity`: how much a checkpoint's actions depend on each input."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.commands import NO_BAR_HELP, add_progress_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sensitivity",
        help="how much a checkpoint's actions depend on each input (images, proprio, text)",
        description="On held-out windows of a dataset, swaps each input between windows (the "
        "third-person image, the wrist image, both, proprio, the instruction) with everything "
        "else fixed, flow-matching noise included, and prints the RMS change of the executed "
        "part of the chunk, the same relative to the proprio swap, the spread of the context "
        "features the action head reads (Z_t for ARPS) and the open-loop error, each with a "
        "95 % bootstrap interval over windows. A blind policy scores 0 on every image swap.",
    )
    p.add_argument("checkpoints", nargs="+", help="checkpoint directories (train --out)")
    p.add_argument("--data", required=True, help="dataset directory (perturbation-suite collect)")
    p.add_argument(
        "--split", default="val", choices=("val", "train", "all"), help="windows (default val)"
    )
    p.add_argument("--windows", type=int, default=256, help="windows drawn (default 256)")
    p.add_argument(
        "--steps", type=int, default=8, help="leading actions compared (default 8, the replan)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the draw, swaps and noise")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_progress_option(p, NO_BAR_HELP)
    p.set_defaults(func=cmd_sensitivity)


def cmd_sensitivity(args: argparse.Namespace) -> int:
    from bench.analysis.sensitivity import draw_windows, measure
    from bench.core.errors import UserError
    from bench.data.windows import WindowDataset
    from bench.policies.checkpoint import CheckpointPolicy

    if args.windows < 2 or args.steps < 1:
        raise UserError("--windows must be >= 2 and --steps >= 1")
    policies = [CheckpointPolicy(Path(c)) for c in args.checkpoints]  # fail before any work
    dataset = WindowDataset(args.data, split=args.split)
    windows = draw_windows(dataset, args.windows, args.seed)
    size = tuple(windows["frames"].shape[2:4])
    results = {}
    for policy in policies:
        if tuple(policy.image_size) != size:
            raise UserError(
                f"{policy.path}: trained on {tuple(policy.image_size)} px images, the dataset "
                f"{args.data} has {size}"
            )
        results[str(policy.path)] = measure(policy.model, windows, args.steps, args.seed)
    if args.json:
        print(json.dumps({k: v.to_dict() for k, v in results.items()}, indent=1))
        return 0
    for path, report in results.items():
        print(f"## {path}\n\n{report.markdown()}\n")
    return 0
