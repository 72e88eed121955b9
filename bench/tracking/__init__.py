"""Experiment tracking: TensorBoard event files for every training and evaluation, and Weights &
Biases runs when asked (`--track`).

A `Tracker` receives a job's scalars (`log_scalars`: loss terms, learning rate, samples/s, the
sensitivity probe; an evaluation's success per category and level) and, once, its summary
(`log_summary`: the row's switches as hyperparameters, with its final figures). `TrackingOptions`
says where and under which names a job logs; it is plain data, so it travels in a grid job's
parameters to the worker (never in its inputs: tracking changes no job key and no config hash).

Layout on disk (TensorBoard): everything under one root, `runs/tensorboard/` by default (`run`'s
is WORK/tensorboard, `train` and `eval` take `--logdir`), so that `tensorboard --logdir runs/`
shows every job. A *session* directory per trained row and seed (or per checkpoint, or per
evaluated run) holds the hyperparameters, with one run directory per job kind inside it:
`arps-quick/default/s0/{train,eval}` for a grid's row and seed, `<CKPT>/train` for `train --out
CKPT`, `<RESULTS>/<name>/eval` for `eval --results RESULTS` (a folder as its path from the
current directory). TensorBoard's HParams view lists one line per session with the last value
of every scalar of its `train` and `eval` runs.

Nothing here draws random numbers or touches a model: logging leaves a training bit-identical.
The TensorBoard and W&B modules import their libraries when a tracker is opened.

Imports: `bench.core` and, for an evaluation's figures, `bench.store`; the trainer, the grid's
jobs and the commands import it. Its code is in no job's key (`bench.orchestrate.runners.CODE`):
how a job logs never reruns it.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.tracking.base import (
    DEFAULT_PROJECT,
    WANDB_INSTALL,
    Tracker,
    Trackers,
    TrackingOptions,
    WandbSettings,
    hparam_value,
    require_wandb,
)


def open_tracker(
    options: TrackingOptions, config: Mapping[str, Any] | None = None, resume_step: int = 0
) -> Trackers:
    """TensorBoard, plus W&B when `options.wandb` is set. `config` is the W&B run's config (the
    resolved training config, or the evaluation's); `resume_step` > 0 hides the events a killed
    run logged past the step it resumes from."""
    from bench.tracking.tensorboard import TensorBoardTracker

    trackers: list[Tracker] = [TensorBoardTracker(Path(options.session), options.kind, resume_step)]
    if options.wandb is not None:
        from bench.tracking.wandb import WandbTracker

        trackers.append(WandbTracker(options, config or {}))
    return Trackers(trackers)


DEFAULT_LOGDIR = Path("runs") / "tensorboard"
"""Where `train` and `eval` write their TensorBoard sessions unless `--logdir` or LOGDIR_ENV say
otherwise: in `run`'s default work folder, beside the grids' sessions."""
LOGDIR_ENV = "ARPS_BENCH_LOGDIR"
"""The environment variable that moves the default TensorBoard root of `train` and `eval`."""


def add_tracking_options(parser: argparse.ArgumentParser, logdir: bool = True) -> None:
    """`--logdir` (with `logdir`), `--track` and the W&B run's project, entity and group
    (ManiSkill baselines' names)."""
    group = parser.add_argument_group(
        "experiment tracking",
        "TensorBoard event files are always written; --track also logs to Weights & Biases "
        "(optional extra: " + WANDB_INSTALL + "; WANDB_MODE=offline logs without a network, "
        "`wandb sync` uploads later)",
    )
    if logdir:
        group.add_argument(
            "--logdir", type=Path, default=None, metavar="DIR",
            help=f"TensorBoard root: sessions go to DIR/<the checkpoint's or results folder's "
            f"path> (default ${LOGDIR_ENV} or {DEFAULT_LOGDIR}/, where `run` logs too: "
            "`tensorboard --logdir runs/` shows every job)",
        )  # fmt: skip
    group.add_argument("--track", action="store_true", help="also log to Weights & Biases")
    group.add_argument(
        "--wandb-project-name", default=DEFAULT_PROJECT, metavar="NAME",
        help=f"W&B project (default {DEFAULT_PROJECT})",
    )  # fmt: skip
    group.add_argument("--wandb-entity", default=None, metavar="NAME",
                       help="W&B entity: user or team (default: the logged-in user)")  # fmt: skip
    group.add_argument("--wandb-group", default=None, metavar="NAME",
                       help="W&B group (default: the grid for `run`, none otherwise)")  # fmt: skip


def session_path(args: argparse.Namespace, folder: str | os.PathLike[str], *names: str) -> Path:
    """A `train` or `eval` command's TensorBoard session: under its root (`--logdir`, else
    $ARPS_BENCH_LOGDIR, else runs/tensorboard), the path of the folder it describes (the
    checkpoint, the results folder) from the current directory where the folder lies below it,
    else from the file system's root; then `names`. Folders of one name in different places so
    get different sessions."""
    root = args.logdir or os.environ.get(LOGDIR_ENV) or DEFAULT_LOGDIR
    absolute = Path(os.path.abspath(folder))
    try:
        relative = absolute.relative_to(Path.cwd())
    except ValueError:
        relative = absolute.relative_to(absolute.anchor)
    return Path(root, relative if relative.parts else absolute.name, *names)


def wandb_settings(args: argparse.Namespace, group: str | None = None) -> WandbSettings | None:
    """The W&B settings of a command's `--track` options (None without `--track`); refuses
    `--track` without the wandb package or without a W&B login (offline mode needs none), before
    the command writes anything."""
    if not getattr(args, "track", False):
        return None
    require_wandb()
    from bench.tracking.wandb import login_problem

    problem = login_problem()
    if problem is not None:
        raise UserError(problem)
    return WandbSettings(
        project=args.wandb_project_name, entity=args.wandb_entity,
        group=args.wandb_group or group,
    )  # fmt: skip


__all__ = [
    "DEFAULT_LOGDIR",
    "DEFAULT_PROJECT",
    "LOGDIR_ENV",
    "Tracker",
    "Trackers",
    "TrackingOptions",
    "WANDB_INSTALL",
    "WandbSettings",
    "add_tracking_options",
    "hparam_value",
    "open_tracker",
    "require_wandb",
    "session_path",
    "wandb_settings",
]
