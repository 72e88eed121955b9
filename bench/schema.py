"""A tiny declarative validator for YAML configs: every error names the file, the field path and
what was expected. Used by suites and ablation grids; imports neither torch nor the simulator."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from bench.errors import ConfigError


class Checker:
    """Validates values of one config file, raising `ConfigError` with the file name attached."""

    def __init__(self, file: str | Path) -> None:
        self.file = str(file)

    def fail(self, path: str, expected: str, got: Any = None) -> None:
        suffix = "" if got is None else f" (got {got!r})"
        raise ConfigError(self.file, path, f"expected {expected}{suffix}")

    def mapping(
        self, value: Any, path: str, required: tuple[str, ...] = (), optional: tuple[str, ...] = ()
    ) -> Mapping[str, Any]:
        """A mapping whose keys are all known; every required key present."""
        if not isinstance(value, Mapping):
            self.fail(path or "<top level>", "a mapping", type(value).__name__)
        allowed = set(required) | set(optional)
        for key in value:
            if not isinstance(key, str) or (allowed and key not in allowed):
                known = ", ".join(sorted(allowed))
                self.fail(join(path, str(key)), f"no unknown key here (known keys: {known})")
        for key in required:
            if key not in value:
                self.fail(join(path, key), "this required key to be present")
        return value

    def number(
        self, value: Any, path: str, lo: float | None = None, hi: float | None = None
    ) -> float:
        """An int or float in [lo, hi]."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(path, "a number", value)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            self.fail(path, f"a number in [{lo}, {hi}]", value)
        return float(value)

    def integer(self, value: Any, path: str, lo: int | None = None, hi: int | None = None) -> int:
        """An int in [lo, hi]."""
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(path, "an integer", value)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            self.fail(path, f"an integer in [{lo}, {hi}]", value)
        return int(value)

    def string(self, value: Any, path: str, choices: tuple[str, ...] | None = None) -> str:
        """A non-empty string, optionally one of `choices`."""
        if not isinstance(value, str) or not value.strip():
            self.fail(path, "a non-empty string", value)
        if choices is not None and value not in choices:
            self.fail(path, f"one of {', '.join(choices)}", value)
        return value

    def boolean(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            self.fail(path, "true or false", value)
        return value

    def sequence(self, value: Any, path: str, min_len: int = 1) -> list[Any]:
        """A list with at least `min_len` items."""
        if not isinstance(value, list):
            self.fail(path, "a list", type(value).__name__)
        if len(value) < min_len:
            self.fail(path, f"a list of at least {min_len} item(s)", value)
        return value

    def each(self, values: list[Any], path: str, check: Callable[[Any, str], Any]) -> list[Any]:
        return [check(v, f"{path}[{i}]") for i, v in enumerate(values)]


def join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def read_yaml(path: str | Path) -> Any:
    """Reads a YAML file; a missing file or a syntax error becomes a ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), "", "expected an existing YAML file")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else ""
        raise ConfigError(str(path), where, f"expected valid YAML ({err})") from None
