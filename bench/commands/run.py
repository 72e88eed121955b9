"""`perturbation-suite run GRID`: train and evaluate every row of an ablation grid."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO, cast

from bench.commands import add_progress_option, progress
from bench.core.devices import add_device_option
from bench.tracking import add_tracking_options, wandb_settings


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run an ablation grid (collect, teachers, train, evaluate), skipping finished jobs",
        description="Expands an ablation grid into jobs (collect demos, train offline teachers, "
        "build caches, train, evaluate), each keyed by a hash of its inputs, and runs those whose "
        "output does not exist yet. Interrupt it at any point and rerun to continue.",
    )
    p.add_argument("grid", type=Path, help="ablation grid file, e.g. suites/ablations/arps.yaml")
    p.add_argument("--profile", help="scale profile: quick, mini or paper (default: the grid's)")
    p.add_argument("--suite", type=Path, help="suite file (default: the grid's `suite`)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")  # fmt: skip
    p.add_argument("--jobs", "-j", type=int, default=2,
                   help="jobs at once on the local executor (default 2); each train job gets "
                   "cores/jobs threads")  # fmt: skip
    p.add_argument("--ray-address",
                   help="Ray cluster address: auto, HOST:6379 or ray://HOST:10001 (default: start "
                   "a local instance); every node must see --work at the same path")  # fmt: skip
    p.add_argument("--ray-cpus", type=int, default=2, help="CPUs of a local Ray instance")
    p.add_argument(
        "--dry-run", action="store_true",
        help="print the plan (what will run, what is cached and why); run nothing",
    )  # fmt: skip
    p.add_argument("--results", type=Path, default=Path("results"),
                   help="results directory (default results/)")  # fmt: skip
    p.add_argument(
        "--work", type=Path, default=Path("runs"),
        help="artefact directory: demos, checkpoints, ledgers, logs (default runs/)",
    )  # fmt: skip
    p.add_argument(
        "--only", default="",
        help="comma-separated row or axis names to run, or `all` (default: the grid's `rows:` "
        "entry for the profile, else every row)",
    )  # fmt: skip
    p.add_argument(
        "--seeds", default="",
        help="comma-separated training seeds of every trained row, in place of the grid's "
        "`seeds` (e.g. 3,4,5 for a replication on seeds disjoint from 0,1,2)",
    )  # fmt: skip
    add_device_option(p, help="torch device of the teacher, cache and training jobs: cpu "
                      "(default), cuda, or auto (cuda where the job runs has a GPU)")  # fmt: skip
    p.add_argument(
        "--gpus-per-train", type=float, default=0.0, metavar="N",
        help="GPUs each teacher, cache and training job requests from Ray (--executor ray; a "
        "fraction such as 0.5 lets jobs share a GPU; default 0)",
    )  # fmt: skip
    p.add_argument(
        "--reuse-other-hosts", action="store_true",
        help="use finished teacher, cache and training jobs trained on another host class (or "
        "on no recorded one) where this host class has none, instead of training them again "
        "here (the default: weights follow the CPU's kernels, docs/orchestration.md)",
    )  # fmt: skip
    add_tracking_options(p, logdir=False)  # a grid logs under --work
    add_progress_option(
        p, "no live view of the jobs and their bars: one plain line per job state change, as "
        "when stdout is not a terminal",
    )  # fmt: skip
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from bench.orchestrate.scheduler import RunArgs, run

    only = tuple(name.strip() for name in args.only.split(",") if name.strip())
    seeds = parse_seeds(args.seeds)
    summary = run(RunArgs(
        grid=args.grid, profile=args.profile, suite=args.suite, executor=args.executor,
        jobs=args.jobs, ray_address=args.ray_address, ray_cpus=args.ray_cpus,
        dry_run=args.dry_run, results=args.results, work=args.work, only=only, seeds=seeds,
        device=args.device, gpus_per_train=args.gpus_per_train, wandb=wandb_settings(args),
        reuse_other_hosts=args.reuse_other_hosts,
    ), out=sys.stdout if progress(args) else cast(TextIO, _NotATerminal(sys.stdout)))  # fmt: skip
    return summary.exit_code


def parse_seeds(text: str, option: str = "--seeds") -> tuple[int, ...]:
    """`0,1,2` -> (0, 1, 2); a clear error naming the option otherwise."""
    from bench.core.errors import UserError

    parts = [part.strip() for part in text.split(",") if part.strip()]
    try:
        return tuple(int(part) for part in parts)
    except ValueError:
        raise UserError(f"{option} {text}: expected comma-separated integers, e.g. 0,1,2") from None


class _NotATerminal:
    """`stream` that says it is not a terminal: the job view then prints plain lines instead of
    redrawing its block of bars in place."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        return self._stream.write(text)

    def flush(self) -> None:
        self._stream.flush()

    def isatty(self) -> bool:
        return False
