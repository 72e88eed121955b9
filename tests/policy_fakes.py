"""Factories for tests/test_policy_specs.py: ones that break the import-spec contract in each way
`eval` must refuse with exit 2, and one with a chosen weights_hash. Importable by spec because
tests/ is on sys.path under pytest."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

NOT_CALLABLE = 3


def raising(**kwargs: Any) -> object:
    """A factory that fails, as one whose weights file is missing would."""
    raise RuntimeError("weights file missing")


class _NoAct:
    name, needs_images = "no-act", False

    def reset(self, task: str, instruction: str, seed: int) -> None:
        pass


def without_act(**kwargs: Any) -> object:
    """Returns an object that cannot be queried for actions."""
    return _NoAct()


class _Hashed(_NoAct):
    def act(self, obs: object) -> None:
        return None

    def weights_hash(self) -> str:
        return self.digest

    def __init__(self, digest: str) -> None:
        self.digest = digest


def hashed(image_sizes: Any, control_mode: str, digest: str = "abc") -> object:
    """A policy whose weights_hash is the `digest` option, to check it enters the run identity."""
    return _Hashed(digest)


class _FailingWhile:
    """Raises at every query while the file `flag` exists (a server that is down), else holds
    still: the episodes of a run made while it failed are errors, those made after are not."""

    name, needs_images, needs_privileged = "failing-while", False, False

    def __init__(self, flag: str) -> None:
        self.flag = Path(flag)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        pass

    def act(self, obs: object) -> np.ndarray:
        if self.flag.exists():
            raise ConnectionError("policy server went away")
        return np.zeros((8, 4), np.float32)


def failing_while(image_sizes: Any, control_mode: str, flag: str) -> object:
    return _FailingWhile(flag)
