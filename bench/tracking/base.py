"""The tracking vocabulary: the Tracker protocol, the options a job carries, the W&B settings."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from bench.core.errors import UserError

WANDB_INSTALL = "pip install 'arps-bench[wandb]'"
DEFAULT_PROJECT = "arps-bench"


class Tracker(Protocol):
    """Where a training or an evaluation sends its figures."""

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        """Scalars at one step; keys are tags such as `loss/action` or `success/camera`."""
        ...

    def log_summary(
        self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int
    ) -> None:
        """The job's hyperparameters and final figures (TensorBoard's HParams view)."""
        ...

    def close(self) -> None:
        """Flushes and closes; the tracker takes no further calls."""
        ...


@dataclass(frozen=True)
class WandbSettings:
    """The W&B run's place, named as ManiSkill's baselines name them."""

    project: str = DEFAULT_PROJECT
    """`--wandb-project-name`."""
    entity: str | None = None
    """`--wandb-entity` (default: the logged-in user's)."""
    group: str | None = None
    """`--wandb-group`; a grid's jobs default to the grid (`arps-quick`)."""


@dataclass(frozen=True)
class TrackingOptions:
    """Where one job logs, and under which names (picklable, JSON-serialisable)."""

    session: str
    """TensorBoard session directory; the job writes its run into `session/kind`."""
    kind: str
    """`train` or `eval` (the W&B job type, the TensorBoard run's directory name)."""
    name: str
    """A run name a person reads: row, seed, kind (`default s0 train`)."""
    hparams: dict[str, Any] = field(default_factory=dict)
    """The row's switches, seed and names, shown in the HParams view."""
    wandb: WandbSettings | None = None
    """Log to W&B as well (`--track`); None: TensorBoard only."""
    step: int = 0
    """Step an evaluation's figures are logged at (the checkpoint's training steps)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrackingOptions:
        data = dict(data)
        wandb = data.pop("wandb", None)
        return cls(wandb=WandbSettings(**wandb) if wandb else None, **data)


class Trackers:
    """Several trackers as one: every call goes to each of them."""

    def __init__(self, trackers: Sequence[Tracker]) -> None:
        self.trackers = list(trackers)

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        for tracker in self.trackers:
            tracker.log_scalars(values, step)

    def log_summary(
        self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int
    ) -> None:
        for tracker in self.trackers:
            tracker.log_summary(hparams, metrics, step)

    def close(self) -> None:
        for tracker in self.trackers:
            tracker.close()


def require_wandb() -> None:
    """Refuses `--track` when the optional `wandb` package is missing, naming the install."""
    import importlib.util

    if importlib.util.find_spec("wandb") is None:
        raise UserError(
            f"--track: logs to Weights & Biases, which is not installed: {WANDB_INSTALL} "
            "(or pip install wandb)"
        )


def hparam_value(value: Any) -> bool | int | float | str:
    """A value TensorBoard's HParams view and W&B's config accept: numbers, bools and strings
    as they are, anything else (None, lists) as its text."""
    if isinstance(value, bool | int | float | str):
        return value
    return "none" if value is None else str(value)
