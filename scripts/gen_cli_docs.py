"""Writes the command reference of docs/cli.md from the CLI's own parser.

The part of the page between the markers `<!-- cli:start -->` and `<!-- cli:end -->` is
generated: an index of the subcommands, then a section per subcommand (and per nested one, such
as `benchmark harness`) with its description, usage, a table of its arguments and options and
its epilog. The prose around the markers is written by hand and kept as it is. Run it after
changing a subcommand; `--check` exits 1 when the page differs from what it would write
(tests/test_cli_docs.py runs it so).

    python scripts/gen_cli_docs.py            # rewrite docs/cli.md
    python scripts/gen_cli_docs.py --check    # exit 1 if docs/cli.md is stale
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PAGE = REPO / "docs" / "cli.md"
START, END = "<!-- cli:start -->", "<!-- cli:end -->"
# Usage lines and epilogs are wrapped by argparse at the terminal's width: fixed here, so that
# the page does not depend on the terminal it was generated in.
WIDTH = 100


@dataclass(frozen=True)
class Command:
    """One subcommand: its words after `perturbation-suite`, its one-line help and its parser."""

    words: str
    summary: str
    parser: argparse.ArgumentParser


def commands(parser: argparse.ArgumentParser, prefix: str = "") -> Iterator[Command]:
    """Every subcommand below `parser`, depth first in the order `--help` lists them."""
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        summaries = {a.dest: a.help or "" for a in action._choices_actions}
        for name, child in action.choices.items():
            words = f"{prefix}{name}"
            yield Command(words, summaries.get(name, ""), child)
            yield from commands(child, f"{words} ")


def cell(text: str) -> str:
    """Text fit for one Markdown table cell: one line, pipes escaped."""
    return re.sub(r"\s+", " ", text).strip().replace("|", "\\|")


def option_rows(parser: argparse.ArgumentParser) -> list[str]:
    """The table rows of a parser's arguments: how it is written, its default, what it does."""
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
            continue
        if action.help == argparse.SUPPRESS:
            continue
        invocation = formatter._format_action_invocation(action)
        text = formatter._expand_help(action) if action.help else ""
        if action.required and action.option_strings:
            text += " (required)"
        rows.append(f"| `{cell(invocation)}` | {default(action)} | {cell(text)} |")
    return rows


def default(action: argparse.Action) -> str:
    """A default worth showing: not for flags, positionals or options without one."""
    value = action.default
    flag = isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction)
    if flag or not action.option_strings or value in (None, argparse.SUPPRESS, [], ""):
        return ""
    if isinstance(value, list | tuple):  # as it would be typed: comma-separated
        value = ",".join(map(str, value))
    return f"`{cell(str(value))}`"


def section(command: Command) -> list[str]:
    """The Markdown of one subcommand."""
    parser = command.parser
    depth = "####" if " " in command.words else "###"
    lines = [f"{depth} `{command.words}`", ""]
    intro = parser.description or command.summary
    if intro:
        lines += [cell(intro), ""]
    # Continuation lines are indented under "usage: ", which the block leaves out.
    usage = parser.format_usage().removeprefix("usage: ").rstrip()
    usage = "\n".join(line.removeprefix(" " * len("usage: ")) for line in usage.splitlines())
    lines += ["```", usage, "```", ""]
    rows = option_rows(parser)
    if rows:
        lines += ["| argument | default | what |", "|---|---|---|", *rows, ""]
    subs = [c for c in commands(parser) if " " not in c.words]
    if subs:
        names = ", ".join(f"`{command.words} {c.words}`" for c in subs)
        lines += [f"Subcommands: {names}.", ""]
    epilog = parser.epilog() if callable(parser.epilog) else parser.epilog
    if epilog:
        lines += ["```text", epilog.rstrip(), "```", ""]
    return lines


def reference(parser: argparse.ArgumentParser) -> str:
    """The generated part of the page: the index, then every subcommand."""
    top = list(commands(parser))
    lines = [
        "## Every command",
        "",
        "Generated from the parser by `python scripts/gen_cli_docs.py` (do not edit by hand; "
        "`tests/test_cli_docs.py` fails when it is stale). `perturbation-suite COMMAND --help` "
        "prints the same.",
        "",
        "| command | what |",
        "|---|---|",
        *(
            f"| [`{c.words}`](#{anchor(c.words)}) | {cell(c.summary)} |"
            for c in top
            if " " not in c.words
        ),
        "",
    ]
    for command in top:
        lines += section(command)
    return "\n".join(lines).rstrip() + "\n"


def anchor(words: str) -> str:
    """GitHub's anchor of a heading "`words`": lower case, spaces to dashes, no backticks."""
    return re.sub(r"[^\w\- ]", "", words.lower()).replace(" ", "-")


def render(page: str) -> str:
    """`page` with its generated part replaced by the current reference."""
    if str(REPO) not in sys.path:  # run as a script, from any directory
        sys.path.insert(0, str(REPO))
    from bench.cli import build_parser

    if START not in page or END not in page:
        raise SystemExit(f"{PAGE.relative_to(REPO)}: expected the markers {START} and {END}")
    head, rest = page.split(START, 1)
    _, tail = rest.split(END, 1)
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)  # read by argparse's formatters when they are created
    try:
        parser = build_parser()
        parser.prog = "perturbation-suite"
        generated = reference(parser)
    finally:
        if columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = columns
    return f"{head}{START}\n{generated}{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    options = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    options.add_argument("--check", action="store_true", help="exit 1 if the page is stale")
    args = options.parse_args(argv)
    current = PAGE.read_text()
    fresh = render(current)
    if args.check:
        if fresh != current:
            print(f"{PAGE.relative_to(REPO)} is stale: run python scripts/gen_cli_docs.py",
                  file=sys.stderr)  # fmt: skip
            return 1
        return 0
    PAGE.write_text(fresh)
    print(f"wrote {PAGE.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
