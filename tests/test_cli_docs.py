"""docs/cli.md is generated from the parser (scripts/gen_cli_docs.py): it names every subcommand
of `--help` and every option of every command, and this test fails when it is stale."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

from test_cli_help import subparsers

from bench.cli import build_parser

REPO = Path(__file__).resolve().parent.parent
PAGE = REPO / "docs" / "cli.md"


def test_the_page_is_what_the_generator_writes() -> None:
    done = subprocess.run([sys.executable, "scripts/gen_cli_docs.py", "--check"], cwd=REPO,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr or done.stdout


def test_the_page_names_every_subcommand_and_every_option() -> None:
    page = PAGE.read_text()
    for parser in subparsers(build_parser()):
        words = parser.prog.removeprefix("perturbation-suite").strip()
        if words:
            assert f"`{words}`" in page, f"docs/cli.md lacks the subcommand {words!r}"
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert option in page, f"docs/cli.md lacks {parser.prog} {option}"
    for option in ("--name", "--axis", "--replan", "--no-clean-arm", "--retry-errors"):
        assert f"| `{option}" in page.split("### `eval`")[1].split("\n### ")[0]


def test_a_stale_page_is_reported() -> None:
    script = REPO / "scripts" / "gen_cli_docs.py"
    spec = importlib.util.spec_from_file_location("gen_cli_docs", script)
    assert spec is not None and spec.loader is not None
    generator = importlib.util.module_from_spec(spec)
    sys.modules["gen_cli_docs"] = generator  # its dataclass looks its module up there
    try:
        spec.loader.exec_module(generator)
    finally:
        del sys.modules["gen_cli_docs"]
    stale = PAGE.read_text().replace("| `--retry-errors` |", "| `--retry-everything` |")
    assert generator.render(stale) == PAGE.read_text()  # rendering restores it
    assert generator.render(stale) != stale
