"""A tiny declarative validator for YAML configs: every error names the file, the field path and
what was expected. Used by suites and ablation grids; imports neither torch nor the simulator."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from bench.core.errors import ConfigError, DuplicateKeyError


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


def _nearest_yaml(path: Path) -> str:
    """For a missing YAML file: the nearest names of the YAML files beside it (or that its
    directory does not exist), as " (...)"."""
    from bench.core.errors import choices_hint

    if not path.parent.is_dir():
        return f" (no directory {path.parent})"
    names = [p.name for p in path.parent.iterdir() if p.suffix in (".yaml", ".yml")]
    return choices_hint(path.name, names, label=f"YAML files in {path.parent}")


def read_yaml(path: str | Path) -> Any:
    """Reads a YAML file; a missing file, a syntax error or a duplicate key becomes a ConfigError.

    Plain `yaml.safe_load` keeps the last of two equal keys and drops the first without a word,
    so a suite listing `PickCube-v1:` twice would lose a task; here any repeated key, at any depth,
    is refused with both of its lines.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), "", f"expected an existing YAML file{_nearest_yaml(path)}")
    loader = yaml.SafeLoader(path.read_text())
    try:
        node = loader.get_single_node()
        if node is None:  # an empty file
            return None
        _refuse_duplicate_keys(loader, node, str(path))
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else ""
        raise ConfigError(str(path), where, f"expected valid YAML ({err})") from None
    finally:
        loader.dispose()


MERGE_TAG = "tag:yaml.org,2002:merge"


def _refuse_duplicate_keys(loader: yaml.SafeLoader, root: yaml.Node, file: str) -> None:
    """Walks the composed node tree (before construction, where every key and its line are still
    visible) and raises DuplicateKeyError for the repeated key that comes first in the file.

    Merge keys (`<<: *anchor`) are not compared: overriding a merged key is what they are for.
    An anchored node is checked once, where it is defined.
    """
    seen: set[int] = set()
    found: list[DuplicateKeyError] = []
    stack: list[tuple[yaml.Node, str]] = [(root, "")]
    while stack:
        node, path = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            stack += [(item, f"{path}[{i}]") for i, item in enumerate(node.value)]
        elif isinstance(node, yaml.MappingNode):
            stack += _check_mapping(loader, node, path, file, found)
    if found:
        raise min(found, key=lambda err: err.line)


def _check_mapping(
    loader: yaml.SafeLoader,
    node: yaml.MappingNode,
    path: str,
    file: str,
    found: list[DuplicateKeyError],
) -> list[tuple[yaml.Node, str]]:
    """Appends the repeated keys of one mapping to `found`; returns its values to visit, with
    their field paths."""
    first: dict[Any, int] = {}
    children: list[tuple[yaml.Node, str]] = []
    for key_node, value_node in node.value:
        if key_node.tag == MERGE_TAG:
            continue
        if not isinstance(key_node, yaml.ScalarNode):  # left to the constructor (unhashable)
            children.append((value_node, join(path, "?")))
            continue
        # Keys compare as the values they construct to: `1` and `0x1` are the same key.
        key = loader.construct_object(key_node)
        line = key_node.start_mark.line + 1
        if key in first:
            found.append(DuplicateKeyError(file, path, key, line, first[key]))
        else:
            first[key] = line
        children.append((value_node, join(path, str(key))))
    return children
