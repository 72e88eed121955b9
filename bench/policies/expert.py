"""The scripted expert of a task as a Policy (the oracle row, and the collector of demos)."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.policies.protocol import Observation
from bench.tasks import make_expert


class ExpertPolicy:
    """The scripted expert as a Policy: one action per query, from privileged state only."""

    name = "expert"
    needs_images = False
    needs_privileged = True

    def __init__(self) -> None:
        self._expert: Any = None

    def reset(self, task: str, instruction: str, seed: int) -> None:
        """A fresh expert of the task's adapter (UserError when the task has none)."""
        self._expert = make_expert(task)

    def act(self, obs: Observation) -> np.ndarray:
        assert self._expert is not None, "reset() first"
        return self._expert.step(obs.privileged)[None]
