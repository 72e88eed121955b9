"""Errors that the CLI turns into a one-line message and exit status 2 (no traceback)."""

from __future__ import annotations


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
