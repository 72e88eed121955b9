"""`perturbation-suite latency`: inference latency per action chunk, ARPS vs Fast-WAM-style."""

from __future__ import annotations

import argparse
import json

from bench.commands.train import parse_sets
from bench.core.devices import add_device_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "latency",
        help="inference latency per action chunk, ARPS vs Fast-WAM-style",
        description="Builds the ARPS and the Fast-WAM-style inference models of a profile (same "
        "width and depth), times them alternately in one process after a warm-up and prints the "
        "median per chunk and per stage (latent encoding, video-expert prefill, state predictor, "
        "action denoising) and the ratio Fast-WAM / ARPS.",
    )
    p.add_argument("--profile", default="quick", help="scale profile name or YAML path")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile field (see `train --help`)",
    )
    add_device_option(p)
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1, as in evaluation workers)",
    )
    p.add_argument("--image-size", type=int, default=64, help="square image side in pixels")
    p.add_argument("--iters", type=int, default=20, help="timed chunks per model")
    p.add_argument("--warmup", type=int, default=3, help="untimed chunks per model first")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_latency)


LATENCY_BAR = 0.87  # ARPS end to end at most this fraction of the Fast-WAM-style baseline


def cmd_latency(args: argparse.Namespace) -> int:
    import torch

    from bench.core.devices import resolve_device
    from bench.core.errors import UserError
    from bench.training.trainer import resolve_config
    from models.latency import compare_latency

    torch.set_num_threads(args.threads)
    cfg = resolve_config(args.profile, parse_sets(args.set))
    device = resolve_device(args.device)
    try:
        report = compare_latency(cfg.model, args.image_size, device, args.warmup, args.iters)
    except ValueError as err:
        raise UserError(str(err)) from None
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"latency per action chunk, profile {cfg.profile}, {report['device']}, "
        f"{report['threads']} thread(s), median of {args.iters} after {args.warmup} warm-up"
    )
    stages = list(report["median_s"]["arps"])
    print(f"{'stage':<18}" + "".join(f"{name:>12}" for name in report["median_s"]))
    for stage in stages:
        row = "".join(f"{1e3 * report['median_s'][n][stage]:>10.2f}ms" for n in report["median_s"])
        print(f"{stage:<18}{row}")
    quart = report["quartiles_s"]
    spread = "".join(
        f"{1e3 * quart[n]['total'][0]:.1f}-{1e3 * quart[n]['total'][1]:.1f}".rjust(12)
        for n in report["median_s"]
    )
    print(f"{'total p25-p75 ms':<18}{spread}")
    print(f"video layers run: {report['video_layers']}")
    ratio = report["ratio_arps_over_fast_wam"]
    verdict = "meets" if ratio <= LATENCY_BAR else "does not meet"
    print(
        f"ratio arps / fast_wam (total): {ratio:.2f} ({verdict} the report's bar of "
        f"<= {LATENCY_BAR}; it measured 306 vs 353 ms)"
    )
    return 0
