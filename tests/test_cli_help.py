"""Every subcommand's `--help` renders, with no leftover format fields or Python reprs.

argparse %-formats help strings, so an unescaped `%` in one ("10 % slower") either raises or, as
happened to `benchmark harness`, pulls the action's attribute dict into the text; a doubled `%%`
in a description (never %-formatted) is printed as is. Neither shows up without rendering.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from bench.cli import build_parser

REPO = Path(__file__).resolve().parent.parent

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


# Heavy packages only the commands that use them import: building the parser (every `--help`,
# every argument error) must not pay for them.
HEAVY = ("torch", "mani_skill", "sapien", "matplotlib", "scipy", "pandas")


def test_building_the_parser_imports_no_heavy_package() -> None:
    """In a fresh interpreter, so that other tests' imports do not hide one."""
    probe = (
        "import sys; from bench.cli import build_parser; build_parser(); "
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "", f"building the parser imported {done.stdout.strip()}"


def test_an_argument_error_exits_2_without_heavy_imports() -> None:
    probe = (
        "import sys\nfrom bench.cli import main\ntry:\n    main(['eval'])\n"
        "except SystemExit as e:\n"
        f"    print(e.code, ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.stdout.split() == ["2"], (done.stdout, done.stderr)
    assert "the following arguments are required: suite" in done.stderr
