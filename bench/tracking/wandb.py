"""Weights & Biases runs (`--track`): the same scalars and summary as TensorBoard.

Each job is one W&B run: job type `train` or `eval`, the group (a grid's jobs share the grid's),
the resolved configuration as its config, the row's hyperparameters merged in. W&B's own
environment applies: `WANDB_MODE=offline` writes the run under `wandb/` beside the TensorBoard
session without a network, for `wandb sync` to upload later.

A missing login is found before a command writes anything (`login_problem`, asked by
`bench.tracking.wandb_settings`): `wandb.init` would otherwise stop with a traceback after the
checkpoint folder was begun. Any other refusal of `wandb.init` is one line too.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bench.core.errors import UserError
from bench.tracking.base import TrackingOptions, hparam_value, require_wandb

LOGIN_HINT = (
    "run `wandb login` (or set WANDB_API_KEY), or log without a network with WANDB_MODE=offline "
    "and upload later with `wandb sync`"
)


def login_problem() -> str | None:
    """Why `wandb.init` would stop for a login, asked without a network and without a prompt:
    None in W&B's offline or disabled mode or where credentials are configured (WANDB_API_KEY,
    the ~/.netrc entry `wandb login` writes, W&B's settings files), else what to do. It reads
    W&B's settings as `wandb.init` will (its process-wide settings: environment and files). On a
    wandb whose internals differ from the ones asked here, it says nothing and leaves the
    question to `wandb.init`."""
    import wandb

    try:
        from wandb.sdk import wandb_setup
        from wandb.sdk.lib import wbauth

        settings = wandb_setup.singleton().settings
        if settings._offline or settings._noop:
            return None
        auth = wbauth.authenticate_session(
            host=settings.base_url, source="--track", prompt=False, update_session=False
        )
    except wandb.errors.AuthenticationError as err:  # a key of the wrong form, e.g.
        reason = str(err).rstrip(".")
        return f"--track: the W&B credentials are not usable: {reason}; {LOGIN_HINT}"
    except Exception:  # another wandb version: wandb.init decides
        return None
    if auth is not None:
        return None
    return f"--track: no W&B login for {settings.base_url}: {LOGIN_HINT}"


class WandbTracker:
    """One W&B run per job."""

    def __init__(self, options: TrackingOptions, config: Mapping[str, Any]) -> None:
        require_wandb()
        import wandb

        settings = options.wandb
        assert settings is not None
        directory = Path(options.session)
        directory.mkdir(parents=True, exist_ok=True)
        try:
            self.run = wandb.init(
                project=settings.project, entity=settings.entity, group=settings.group,
                job_type=options.kind, name=options.name, dir=str(directory),
                config={**dict(config), **{k: hparam_value(v) for k, v in options.hparams.items()}},
                reinit="finish_previous",
            )  # fmt: skip
        except wandb.errors.Error as err:  # a login, a server or a setting W&B refuses
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise UserError(f"--track: W&B refused to start the run: {first}") from None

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
