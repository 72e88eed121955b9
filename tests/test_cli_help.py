"""Every subcommand's `--help` renders, with no leftover format fields or Python reprs.

argparse %-formats help strings, so an unescaped `%` in one ("10 % slower") either raises or, as
happened to `benchmark harness`, pulls the action's attribute dict into the text; a doubled `%%`
in a description (never %-formatted) is printed as is. Neither shows up without rendering.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator

from bench.cli import build_parser

# Leftovers of %-formatting: a field that was not expanded, a doubled percent sign that was not
# collapsed, or the repr of an argparse action (its attribute dict) pasted into the text.
LEFTOVERS = re.compile(r"%\(|%%|\{'option_strings'|'dest': |<argparse\.")


def subparsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """`parser` and every parser below it, depth first (e.g. `benchmark harness`)."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases map to one parser
                yield from subparsers(child)


def test_every_help_renders_without_format_leftovers() -> None:
    parsers = list(subparsers(build_parser()))
    progs = {p.prog for p in parsers}
    assert {"perturbation-suite eval", "perturbation-suite benchmark harness"} <= progs
    for parser in parsers:
        text = parser.format_help() + parser.format_usage()
        found = LEFTOVERS.search(text)
        assert found is None, f"{parser.prog} --help: {found.group(0)!r} in\n{text}"


def test_benchmark_harness_help_shows_its_bar() -> None:
    benchmark = next(p for p in subparsers(build_parser()) if p.prog.endswith(" benchmark"))
    assert re.search(r"harness\s+evaluation vs a bare loop \(bar: <= \d+ % slower\)",
                     benchmark.format_help())  # fmt: skip
