"""Experiment tracking: TensorBoard event files for every training and evaluation, and Weights &
Biases runs when asked (`--track`).

A `Tracker` receives a job's scalars (`log_scalars`: loss terms, learning rate, samples/s, the
sensitivity probe; an evaluation's success per category and level) and, once, its summary
(`log_summary`: the row's switches as hyperparameters, with its final figures). `TrackingOptions`
says where and under which names a job logs; it is plain data, so it travels in a grid job's
parameters to the worker (never in its inputs: tracking changes no job key and no config hash).

Layout on disk (TensorBoard): a *session* directory per trained row and seed (or per evaluated
run), holding the hyperparameters, with one run directory per job kind inside it, e.g.
`runs/tensorboard/arps-quick/default/s0/{train,eval}`. TensorBoard's HParams view lists one line
per session with the last value of every scalar of its `train` and `eval` runs.

Nothing here draws random numbers or touches a model: logging leaves a training bit-identical.
The TensorBoard and W&B modules import their libraries when a tracker is opened.

Imports: `bench.core` and, for an evaluation's figures, `bench.store`; the trainer, the grid's
jobs and the commands import it. Its code is in no job's key (`bench.orchestrate.runners.CODE`):
how a job logs never reruns it.
"""

from __future__ import annotations

import argparse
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


def add_tracking_options(parser: argparse.ArgumentParser) -> None:
    """`--track` and the W&B run's project, entity and group (ManiSkill baselines' names)."""
    group = parser.add_argument_group(
        "experiment tracking",
        "TensorBoard event files are always written; --track also logs to Weights & Biases "
        "(optional extra: " + WANDB_INSTALL + "; WANDB_MODE=offline logs without a network, "
        "`wandb sync` uploads later)",
    )
    group.add_argument("--track", action="store_true", help="also log to Weights & Biases")
    group.add_argument(
        "--wandb-project-name", default=DEFAULT_PROJECT, metavar="NAME",
        help=f"W&B project (default {DEFAULT_PROJECT})",
    )  # fmt: skip
    group.add_argument("--wandb-entity", default=None, metavar="NAME",
                       help="W&B entity: user or team (default: the logged-in user)")  # fmt: skip
    group.add_argument("--wandb-group", default=None, metavar="NAME",
                       help="W&B group (default: the grid for `run`, none otherwise)")  # fmt: skip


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
    "DEFAULT_PROJECT",
    "Tracker",
    "Trackers",
    "TrackingOptions",
    "WANDB_INSTALL",
    "WandbSettings",
    "add_tracking_options",
    "hparam_value",
    "open_tracker",
    "require_wandb",
    "wandb_settings",
]
