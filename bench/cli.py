"""`perturbation-suite`: a thin CLI. Every subcommand lives in `bench/commands/<name>.py` and calls
one library function that tests can call too."""

from __future__ import annotations

import argparse
import importlib
import os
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


EXIT_CLOSED_PIPE = 141
"""Exit status when the reader of stdout went away (`... | head -1`): 128 + SIGPIPE, what a shell
reports for a Unix tool that the signal stopped."""


def main(argv: list[str] | None = None) -> int:
    try:
        return _run(argv)
    except BrokenPipeError:
        if stdout_closed() is False:
            raise  # another pipe or socket broke: not the reader of our output
        return closed_pipe()


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help or a usage error: what it printed is flushed here,
        sys.stdout.flush()  # where a closed pipe is caught, not in the interpreter's exit
        if done.code == 0 and stdout_closed():  # argparse itself drops a failed write of help
            return closed_pipe()
        raise
    if not getattr(args, "func", None):
        parser.print_help()
        sys.stdout.flush()
        return 2
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()
        return status
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def stdout_closed() -> bool | None:
    """Whether stdout is a pipe whose reader has gone (poll reports an error on its write end);
    None where that cannot be asked (no descriptor behind sys.stdout, no poll)."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):
        return None


def closed_pipe() -> int:
    """Stops quietly when stdout's reader has gone (`list ... | head -1`), as `cat` or `grep`
    do: stdout is pointed at /dev/null so that the interpreter's last flush of the unwritten
    rest raises nothing either."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no file descriptor behind sys.stdout (captured in tests)
        pass
    return EXIT_CLOSED_PIPE


if __name__ == "__main__":
    sys.exit(main())
