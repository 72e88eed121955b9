"""Weights & Biases runs (`--track`): the same scalars and summary as TensorBoard.

Each job is one W&B run: job type `train` or `eval`, the group (a grid's jobs share the grid's),
the resolved configuration as its config, the row's hyperparameters merged in. W&B's own
environment applies: `WANDB_MODE=offline` writes the run under `wandb/` beside the TensorBoard
session without a network, for `wandb sync` to upload later.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bench.tracking.base import TrackingOptions, hparam_value, require_wandb


class WandbTracker:
    """One W&B run per job."""

    def __init__(self, options: TrackingOptions, config: Mapping[str, Any]) -> None:
        require_wandb()
        import wandb

        settings = options.wandb
        assert settings is not None
        directory = Path(options.session)
        directory.mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(
            project=settings.project, entity=settings.entity, group=settings.group,
            job_type=options.kind, name=options.name, dir=str(directory),
            config={**dict(config), **{k: hparam_value(v) for k, v in options.hparams.items()}},
            reinit="finish_previous",
        )  # fmt: skip

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        numbers = {
            k: float(v) for k, v in values.items()
            if isinstance(v, int | float) and not isinstance(v, bool)
        }  # fmt: skip
        if numbers:
            self.run.log(numbers, step=step)

    def log_summary(
        self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int
    ) -> None:
        self.run.config.update({k: hparam_value(v) for k, v in hparams.items()},
                               allow_val_change=True)  # fmt: skip
        self.log_scalars(metrics, step)
        self.run.summary.update(dict(metrics))

    def close(self) -> None:
        self.run.finish()
