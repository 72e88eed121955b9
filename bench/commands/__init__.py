"""CLI subcommands. Each module defines ``register(subparsers)`` adding one or more subcommands
whose handler is ``args.func(args) -> int``; handlers call one library function each.

Every long-running subcommand (eval, collect, experts, train, teacher-train, cache, diagnose,
run, inspect, sensitivity, analyze) takes the same progress flag through `add_progress_option`,
so a script or a CI job can pass `--no-progress` to any of them."""

from __future__ import annotations

import argparse
from collections.abc import Callable

PROGRESS_HELP = "no progress bars or progress lines on stderr (the results still print)"
NO_BAR_HELP = (
    "accepted by every long-running command; this one draws no progress bar (its lines are "
    "its results)"
)


def add_progress_option(parser: argparse.ArgumentParser, help: str = PROGRESS_HELP) -> None:
    """Adds `--no-progress` (dest `no_progress`, default False) to a subcommand's parser."""
    parser.add_argument("--no-progress", action="store_true", help=help)


def progress(args: argparse.Namespace) -> bool:
    """Whether the command draws its progress: not when `--no-progress` was given."""
    return not getattr(args, "no_progress", False)


class DeferredEpilogFormatter(argparse.RawDescriptionHelpFormatter):
    """A raw-description formatter that also accepts a zero-argument function as text and calls
    it only when the help is printed. An epilog listing, say, the trainer's `--set` keys needs
    torch; computing it while the parser is built would make every command pay for it."""

    def add_text(self, text: str | Callable[[], str] | None) -> None:
        super().add_text(text() if callable(text) else text)
