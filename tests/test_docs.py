"""The documentation holds up as written: every link and anchor of README.md, docs/ and the
hand-written READMEs of examples/ and results/ resolves, docs/models.md stays short, and every
`perturbation-suite` command of the README's and the design pages' bash blocks parses with the
CLI, reads only files that exist or that an earlier line of its block writes, and, where that is
cheap, runs (`list`, `show`, `describe`; `run` as a dry run, which plans the grid's jobs).

Journal pages are dated records of what ran at their commit, so their commands are not held to
today's CLI; their links are. The tour's commands run for real in tests/test_readme.py (slow).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from bench.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
MODELS_MAX_CHARS = 15_000
PAGES = sorted(
    {
        ROOT / "README.md",
        *ROOT.glob("docs/**/*.md"),
        *ROOT.glob("examples/*/README.md"),
        *ROOT.glob("results/*/README.md"),
    }  # fmt: skip
)
COMMAND_PAGES = [ROOT / "README.md", *sorted(ROOT.glob("docs/*.md"))]
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


# -- links and anchors ---------------------------------------------------------------------------


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: its text (a link's label, no markup) lower-cased, every
    character but letters, digits, `_`, `-` and spaces dropped, spaces turned into `-`."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).strip().lower()
    kept = "".join(
        c for c in text
        if c in "-_ " or unicodedata.category(c)[0] in "LN"
    )  # fmt: skip
    return kept.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors of a page's headings (outside code blocks), a repeated one numbered -1, -2."""
    seen: dict[str, int] = {}
    out = set()
    for match in re.finditer(r"^#{1,6}[ \t]+(.+?)[ \t#]*$", FENCE.sub("", page.read_text()), re.M):
        base = slug(match.group(1))
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.add(base if count == 0 else f"{base}-{count}")
    return out


def links(page: Path) -> list[str]:
    """Every link target of a page's prose (not of its code blocks or inline code)."""
    text = re.sub(r"`[^`\n]*`", "", FENCE.sub("", page.read_text()))
    return re.findall(r"\]\(\s*([^)\s]+)(?:\s+\"[^\"]*\")?\s*\)", text)


def broken_links(page: Path, root: Path = ROOT) -> list[str]:
    """`page: target (why)` for every link of the page to no file under `root`, or to a heading
    its target page does not have."""
    problems = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):
            continue  # https:, mailto:
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        where = page.relative_to(root)
        if not resolved.is_relative_to(root) or not resolved.exists():
            problems.append(f"{where}: {target} (no such file in the repository)")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            problems.append(f"{where}: {target} (no heading #{anchor} in {resolved.name})")
    return problems


def test_the_slug_is_githubs() -> None:
    assert slug("The table's statistics: the training seed is the unit") == (
        "the-tables-statistics-the-training-seed-is-the-unit"
    )
    assert slug("The plan (`--dry-run`)") == "the-plan---dry-run"
    assert slug("From docs/teachers.md: teacher training times") == (
        "from-docsteachersmd-teacher-training-times"
    )
    assert slug("Seeds 3–5 of `in_domain`") == "seeds-35-of-in_domain"


def test_every_link_and_anchor_resolves() -> None:
    assert len(PAGES) > 20
    problems = [problem for page in PAGES for problem in broken_links(page)]
    assert not problems, "\n".join(problems)


def test_a_stale_anchor_is_caught(tmp_path: Path) -> None:
    """A heading that moved, a `#` line inside a code block, a link in inline code."""
    target = tmp_path / "target.md"
    target.write_text("# Title\n\n## Moved section\n\n```\n## not a heading\n```\n")
    page = tmp_path / "page.md"
    page.write_text("[a](target.md#moved-section) [b](target.md#gone) [c](#title) "
                    "[d](target.md#not-a-heading) `[e](target.md#in-code)` [f](nowhere.md)\n"
                    "# Title\n")  # fmt: skip
    problems = [p.split(": ", 1)[1].split(" (")[0] for p in broken_links(page, tmp_path)]
    assert problems == ["target.md#gone", "target.md#not-a-heading", "nowhere.md"]


def test_the_models_page_is_short() -> None:
    text = (ROOT / "docs" / "models.md").read_text(encoding="utf-8")
    assert len(text) <= MODELS_MAX_CHARS, (
        f"docs/models.md has {len(text)} characters (at most {MODELS_MAX_CHARS})"
    )


# -- the commands of the docs --------------------------------------------------------------------


@dataclass
class Command:
    """One line of a bash block, split as a shell would: its environment assignments and words,
    the files written by the lines before it in its block, and where it stands."""

    where: str
    env: dict[str, str]
    argv: list[str]
    written: set[str] = field(default_factory=set)


def block_commands(page: Path) -> list[Command]:
    """The commands of a page's ```bash blocks, continuation lines joined, comments and a
    trailing `&` dropped; a line's `written` are the files earlier lines of the block write
    (`> FILE`, `cp -r A B`, an `--out`, `--results` or `-o`)."""
    out = []
    text = page.read_text()
    for block in re.finditer(r"^```bash\n(.*?)^```", text, re.S | re.M):
        line_no = text[: block.start()].count("\n") + 2
        written: set[str] = set()
        for offset, line in enumerate(re.sub(r"\\\n\s*", " ", block.group(1)).splitlines()):
            words = [w for w in shlex.split(line, comments=True) if w != "&"]
            env = {}
            while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", words[0]):
                key, _, value = words.pop(0).partition("=")
                env[key] = value
            if not words:
                continue
            out.append(Command(f"{_rel(page)}:{line_no + offset}", env, words, set(written)))
            written |= _writes(words)
    return out


def _writes(words: list[str]) -> set[str]:
    made = {
        words[i + 1] for i, w in enumerate(words[:-1]) if w in (">", "--out", "--results", "-o")
    }
    if words[0] == "cp":
        made.add(words[-1])
    return made


def cli_commands() -> list[Command]:
    commands = [c for page in COMMAND_PAGES for c in block_commands(page)]
    return [c for c in commands if c.argv[0] == "perturbation-suite"]


def test_the_doc_pages_have_commands() -> None:
    assert len(cli_commands()) > 30
    assert {c.argv[1] for c in cli_commands()} >= {"list", "eval", "run", "table", "inspect"}


@pytest.mark.parametrize("command", cli_commands(), ids=lambda c: c.where)
def test_a_documented_command_parses_and_reads_what_exists(command: Command, capsys) -> None:
    parser = build_parser()
    try:
        parser.parse_args(command.argv[1:])
    except SystemExit:
        pytest.fail(f"{command.where}: {shlex.join(command.argv)}: {capsys.readouterr().err}")
    for word in command.argv[1:]:
        if not re.search(r"\.ya?ml$", word) or word.isupper():
            continue  # not a file, or a placeholder such as SUITE
        assert (ROOT / word).is_file() or word in command.written, (
            f"{command.where}: {word} is neither in the repository nor written by an earlier "
            f"line of the block"
        )


def _cheap(command: Command) -> bool:
    """What runs in seconds without a simulator: listings of a suite in the repository, and a
    grid's plan (`run --dry-run`, on this machine's devices, with the local executor)."""
    words = command.argv
    if words[1] in ("list", "show", "describe"):
        return not words[2].isupper()
    if words[1] == "run":
        return "--executor" not in words and "--device" not in words
    return False


CHEAP = [c for c in cli_commands() if _cheap(c)]


def test_the_cheap_commands_are_found() -> None:
    assert {c.argv[1] for c in CHEAP} >= {"list", "show", "run"}
    assert len([c for c in CHEAP if c.argv[1] == "run"]) >= 5


@pytest.fixture
def project(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A directory to run documented commands in: the repository's suites/ and examples/, so that
    whatever a command writes stays out of the repository."""
    for name in ("suites", "examples"):
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("command", CHEAP, ids=lambda c: c.where)
def test_a_cheap_documented_command_runs(command: Command, project: Path, capsys) -> None:
    """As written, from a project folder (a `run` as its dry run), after the lines of its block
    that make files for it (the `sed` that writes a grid)."""
    for earlier in block_commands(ROOT / command.where.split(":")[0]):
        if earlier.where == command.where:
            break
        if earlier.argv[0] == "sed" and ">" in earlier.argv:
            subprocess.run(shlex.join(earlier.argv).replace("'>'", ">"), shell=True, check=True,
                           cwd=project)  # fmt: skip
    argv = command.argv[1:] + (["--dry-run"] if command.argv[1] == "run" else [])
    if command.env:  # W&B, say, reads its environment once per process: a fresh one
        done = subprocess.run([sys.executable, "-m", "bench.cli", *argv], cwd=project,
                              env=os.environ | command.env, capture_output=True, text=True,
                              timeout=300)  # fmt: skip
        status, out, err = done.returncode, done.stdout, done.stderr
    else:
        status = main(argv)
        out, err = capsys.readouterr()
    assert status == 0, f"{command.where}: {shlex.join(command.argv)}\n{err[-2000:]}"
    assert out.strip(), command.where
    assert not (ROOT / "arps_bf16.yaml").exists()
