"""TensorBoard event files: one run directory per job, its hyperparameters in the session.

A job writes its scalars into `SESSION/KIND` (`KIND` is `train` or `eval`) and its summary's
hyperparameters into `SESSION` itself: TensorBoard's HParams plugin takes a directory with
hyperparameters as a session and reads the last value of every scalar in its subdirectories,
so one line of the HParams table holds a row's seed, its switches, its final losses and its
success rates. The experiment (which hyperparameters and metrics exist) is left for the plugin
to infer from the sessions, so the sessions of a grid may differ in their switches.

A fresh start clears the job's own earlier event files (a run of another configuration under the
same name); a resumed training hides the events past its resume step (SummaryWriter's
`purge_step`), so a curve never shows a step twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bench.tracking.base import hparam_value

EVENT_PREFIX = "events.out.tfevents."
FLUSH_SECS = 10  # a running training's curves reach TensorBoard within this many seconds


def clear_events(directory: Path) -> None:
    """Removes the event files directly in `directory` (not in its subdirectories)."""
    if directory.is_dir():
        for path in directory.glob(EVENT_PREFIX + "*"):
            path.unlink(missing_ok=True)


class TensorBoardTracker:
    """Scalars into `session/kind`, hyperparameters into `session`."""

    def __init__(self, session: Path, kind: str, resume_step: int = 0) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.session, self.kind = Path(session), kind
        run_dir = self.session / kind
        if resume_step <= 0:
            clear_events(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        # The steps after the resume step were logged before the kill and are logged again.
        purge = resume_step + 1 if resume_step > 0 else None
        self.writer = SummaryWriter(str(run_dir), purge_step=purge, flush_secs=FLUSH_SECS)

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        for tag, value in values.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                continue  # a non-number (a name, a missing figure) is not a scalar
            self.writer.add_scalar(tag, float(value), global_step=step)

    def log_summary(
        self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int
    ) -> None:
        """The hyperparameters into the session (replacing a previous job's), the metrics as
        scalars of this job's run."""
        from torch.utils.tensorboard import SummaryWriter
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        self.log_scalars(metrics, step)
        values = {k: hparam_value(v) for k, v in hparams.items()}
        _, start, end = hparams_summary(values, {})
        clear_events(self.session)
        writer = SummaryWriter(str(self.session), flush_secs=FLUSH_SECS)
        try:
            for proto in (start, end):
                writer.file_writer.add_summary(proto)  # type: ignore[union-attr]
        finally:
            writer.close()

    def close(self) -> None:
        self.writer.close()
