"""`perturbation-suite train` and `train-throughput`: train a policy; measure training speed."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from bench.commands import DeferredEpilogFormatter, add_progress_option, progress
from bench.core.devices import add_device_option
from bench.core.errors import UserError
from bench.tracking import (
    TrackingOptions,
    WandbSettings,
    add_tracking_options,
    session_path,
    wandb_settings,
)

if TYPE_CHECKING:
    from bench.training.trainer import TrainConfig


def parse_sets(pairs: list[str]) -> dict[str, str]:
    """["key=value", ...] -> {key: value}; a pair without `=` is an error naming it."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set {pair!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def _keys_help() -> str:
    from bench.training.trainer import settable_keys

    lines = [f"  {key:<24} {doc}" for key, doc in settable_keys().items()]
    return "keys for --set (model fields, then training fields):\n" + "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train an ARPS-family policy on demonstrations",
        description="Trains a policy of a scale profile (suites/profiles/) with --set overrides "
        "into a checkpoint directory (safetensors + config.json). Rerunning resumes an "
        "interrupted run and returns a finished one at once.",
        epilog=_keys_help,  # type: ignore[arg-type]  # called by the formatter, see its doc
        formatter_class=DeferredEpilogFormatter,
    )
    p.add_argument("--data", required=True, help="dataset directory (perturbation-suite collect)")
    p.add_argument(
        "--profile", default="quick", help="scale profile: quick, mini, paper or a YAML path"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile field or ablation switch (repeatable)",
    )
    p.add_argument("--out", required=True, help="checkpoint directory")
    add_device_option(p)
    add_tracking_options(p)
    add_progress_option(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "train-throughput",
        help="training samples/s of a profile on a dataset",
        description="Runs training steps (data loading included, no checkpoints) after a "
        "warm-up and prints samples/s, the step's FLOPs (attention included) and the achieved "
        "rate as a fraction of the device's best GEMM rate in fp32 and bf16 (measured by a "
        "short GEMM sweep).",
        epilog=_keys_help,  # type: ignore[arg-type]  # called by the formatter, see its doc
        formatter_class=DeferredEpilogFormatter,
    )
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument("--profile", default="quick", help="scale profile name or YAML path")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override")
    p.add_argument("--steps", type=int, default=20, help="timed steps")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    add_device_option(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_throughput)


def _config(args: argparse.Namespace) -> TrainConfig:
    """The resolved training config of the command's profile, `--set` pairs and `--device`."""
    from dataclasses import replace

    from bench.core.devices import resolve_device
    from bench.training.trainer import resolve_config

    cfg = resolve_config(args.profile, parse_sets(args.set))
    return replace(cfg, device=resolve_device(args.device))


def cmd_train(args: argparse.Namespace) -> int:
    wandb = wandb_settings(args)  # --track without wandb or a login: refused before torch loads
    from bench.training.trainer import train

    cfg = _config(args)
    tracking = _tracking(args, cfg, wandb)
    out = train(cfg, args.data, args.out, progress=progress(args), tracking=tracking)
    done = json.loads((out / "DONE").read_text())
    rate = done.get("samples_per_s")
    speed = f", {rate} samples/s" if rate else " (already finished)"
    where = f" on {done['device']}" if rate and "device" in done else ""
    print(f"checkpoint {out} (config {cfg.hash()}): {done['steps']} steps{speed}{where}")
    return 0


def _tracking(
    args: argparse.Namespace, cfg: TrainConfig, wandb: WandbSettings | None
) -> TrackingOptions:
    """TensorBoard in LOGDIR/<CKPT>/train (and W&B with --track): the `--set` switches, the
    seed and the profile as hyperparameters."""
    from pathlib import Path

    out = Path(args.out)
    resolved = {**cfg.to_dict(), **cfg.model.to_dict()}  # the switches' values, typed
    names = [key.rpartition(".")[2] for key in parse_sets(args.set)]
    hparams = {"profile": cfg.profile, "seed": cfg.seed}
    hparams |= {name: resolved[name] for name in names if name in resolved}
    return TrackingOptions(
        session=str(session_path(args, out)), kind="train", name=f"{out.name} train",
        hparams=hparams, wandb=wandb,
    )  # fmt: skip


def cmd_throughput(args: argparse.Namespace) -> int:
    from bench.training.trainer import measure_throughput

    cfg = _config(args)
    figures = measure_throughput(cfg, args.data, args.steps, args.warmup)
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print(
        f"train-throughput {cfg.profile}: {figures['samples_per_s']:.1f} samples/s "
        f"({figures['steps_per_s']:.2f} steps/s, batch {figures['batch_size']}, "
        f"{figures['threads']} thread(s), {figures['device']}, {figures['precision']}, "
        f"{figures['parameters']:,} parameters)"
    )
    print(limit_line(figures))
    return 0


def limit_line(figures: dict) -> str:
    """The step's FLOPs and achieved rate against the measured GEMM rate of each dtype."""
    fractions = ", ".join(
        f"{share:.1%} of {figures['gemm_gflops_per_s'][dtype]:.1f} GFLOP/s {dtype} GEMM"
        for dtype, share in figures["fraction_of_gemm"].items()
        if share is not None
    )
    return (
        f"  step {figures['flops_per_step'] / 1e9:.2f} GFLOP (attention "
        f"{figures['attention_flops_per_step'] / 1e9:.2f}), {figures['achieved_gflops_per_s']:.1f} "
        f"GFLOP/s achieved: {fractions}"
    )
