"""Errors that the CLI turns into a one-line message and exit status 2 (no traceback)."""

from __future__ import annotations

from collections.abc import Iterable


class UserError(Exception):
    """A mistake in what the user asked for: bad file, bad flag, missing artefact."""


class ConfigError(UserError):
    """A configuration file is invalid at one field.

    Attributes:
        file: the file that holds the bad value.
        field: the dotted path of the field, e.g. ``categories.camera.levels[2].azimuth_deg``.
        expected: what a valid value looks like.
    """

    def __init__(self, file: str, field: str, expected: str) -> None:
        self.file, self.field, self.expected = str(file), field, expected
        where = f"{self.file}: {field}" if field else self.file
        super().__init__(f"{where}: {expected}")


class DuplicateKeyError(ConfigError):
    """A YAML mapping names the same key twice.

    YAML itself lets the second value silently replace the first, so a suite with two
    `PickCube-v1:` entries would lose one task without a word; the loader refuses it instead. The
    message leads with `file:line` (the second occurrence), as editors and terminals link it.

    Attributes:
        key: the repeated key.
        line: the 1-based line of the repeated key.
        first_line: the 1-based line where the key first appears.
    """

    def __init__(self, file: str, field: str, key: object, line: int, first_line: int) -> None:
        super().__init__(
            f"{file}:{line}", field, f"duplicate key {key!r} (first at line {first_line})"
        )
        self.file, self.key, self.line, self.first_line = str(file), key, line, first_line


def choices_hint(name: str, choices: Iterable[str], listing: int = 12, label: str = "valid") -> str:
    """What to say after "X is not in ...": every valid choice where there are at most
    `listing` of them (after `label`), else the nearest few by `difflib` (or that none is near),
    so that a typo names its fix. Returns text starting with " (" and ending with ")"."""
    import difflib

    known = sorted(dict.fromkeys(choices))
    if not known:
        return " (there are none)"
    near = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
    if len(known) <= listing:
        lead = f"did you mean {near[0]!r}? " if near else ""
        return f" ({lead}{label}: {', '.join(known)})"
    if near:
        return f" (nearest: {', '.join(near)}; {len(known)} in all)"
    return f" (none is near it among {len(known)})"
