"""`perturbation-suite`: a thin CLI. Every subcommand lives in `bench/commands/<name>.py` and calls
one library function that tests can call too."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from bench import commands
from bench.core.errors import UserError


def build_parser() -> argparse.ArgumentParser:
    """Collects the subcommands of every module in `bench.commands`."""
    parser = argparse.ArgumentParser(
        prog="perturbation-suite",
        description="Perturbation suites, training and evaluation of ARPS-family policies on "
        "ManiSkill3.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"bench.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
