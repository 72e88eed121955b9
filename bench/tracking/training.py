"""What a training logs, under which tags: the trainer calls these at its logging points."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from bench.tracking import Tracker, TrackingOptions, open_tracker

RUN_FIELDS = {"lr": "train/lr", "samples_per_s": "train/samples_per_s"}


def train_tags(row: Mapping[str, Any]) -> dict[str, float]:
    """A metrics.jsonl line as tags: every loss term under `loss/` (`loss/action`,
    `loss/video`, `loss/state`; `loss/total`, the weighted sum), the learning rate and samples/s
    under `train/`."""
    out = {}
    for key, value in row.items():
        if key == "step":
            continue
        out[RUN_FIELDS.get(key, "loss/total" if key == "loss" else f"loss/{key}")] = value
    return out


def sensitivity_tags(flat: Mapping[str, float]) -> dict[str, float]:
    """The sensitivity probe's figures (`SensitivityReport.flat()`) under `sensitivity/`."""
    return {f"sensitivity/{key.removeprefix('sens_')}": value for key, value in flat.items()}


def open_training_tracker(
    options: TrackingOptions | None, config: Mapping[str, Any], start: int
) -> Tracker | None:
    """The tracker of a training that starts (or resumes) at step `start`; None when the
    training is not tracked."""
    return None if options is None else open_tracker(options, config, resume_step=start)


def finish_training(tracker: Tracker | None, options: TrackingOptions | None, step: int) -> None:
    """The session's hyperparameters, then closes the tracker."""
    if tracker is None or options is None:
        return
    tracker.log_summary(options.hparams, {}, step)
    tracker.close()
