"""What versions a result was made with: the checkout, the source files of a stage, libraries.

- `checkout_version`: `git describe` of the checkout, stored with every evaluation run;
- `source_hash`: a hash of the source files a job kind runs, part of every job key (changing
  what that code does makes the orchestrator redo the job; comments, docstrings and layout do
  not);
- `package_versions`: installed versions of libraries, stored in dataset metadata and job keys.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.metadata
import subprocess
from collections.abc import Iterable
from pathlib import Path

import bench
from bench.core.paths import REPO


@functools.lru_cache(maxsize=1)
def checkout_version() -> str:
    """`git describe --always --dirty --tags` of the checkout, else the package version."""
    if (REPO / ".git").exists():
        try:
            out = subprocess.run(
                ["git", "-C", str(REPO), "describe", "--always", "--dirty", "--tags"],
                capture_output=True,
                text=True,
                timeout=10,
                check=True,
            )
            if out.stdout.strip():
                return out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass  # no git binary or not a usable repository: fall back to the version
    return bench.__version__


def source_hash(root: Path, patterns: Iterable[str], chars: int = 16) -> str:
    """Hash of the relative paths and contents of the files (and directories' .py files) that
    the glob patterns match under root; patterns that match nothing contribute nothing. A Python
    file counts by its syntax tree without docstrings, so that a comment, a docstring or a
    reformatting does not make a grid retrain checkpoints that the change cannot affect (the
    tree's form is the interpreter's: another Python minor version may give other hashes)."""
    files: set[Path] = set()
    for pattern in patterns:
        for match in root.glob(pattern):
            if match.is_dir():
                files.update(p for p in match.rglob("*.py") if "__pycache__" not in p.parts)
            elif match.is_file() and match.suffix in (".py", ".yaml", ".yml", ".json"):
                files.add(match)
    digest = hashlib.sha256()
    for path in sorted(files):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        raw = path.read_bytes()
        digest.update((_code_digest(raw) if path.suffix == ".py" else raw) + b"\0")
    return digest.hexdigest()[:chars]


@functools.lru_cache(maxsize=4096)
def _code_digest(source: bytes) -> bytes:
    """SHA-256 of a Python file's syntax tree without its docstrings (a file that does not parse
    counts by its bytes). Cached by content: a grid plans dozens of jobs over the same files."""
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):
        return hashlib.sha256(source).digest()  # the job that imports it will report the error
    return hashlib.sha256(ast.dump(_Undocumented().visit(tree)).encode()).digest()


class _Undocumented(ast.NodeTransformer):
    """Drops every statement that is a bare string: module, class and function docstrings and
    the attribute docstrings under dataclass fields. No job's output depends on them."""

    def visit_Expr(self, node: ast.Expr) -> ast.Expr | None:
        if isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            return None
        return node


@functools.cache
def package_versions(names: tuple[str, ...]) -> dict[str, str]:
    """Installed version of each distribution, "absent" where it is not installed."""
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
