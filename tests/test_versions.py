"""The source hash in every job key: what a change must touch to make a grid redo a job."""

from __future__ import annotations

from pathlib import Path

from bench.core.versions import source_hash

MODULE = '''"""A module docstring."""

from dataclasses import dataclass


@dataclass
class Config:
    """A config."""

    width: int = 64
    """Hidden width."""


def scale(x: float) -> float:
    """Doubles x."""
    return 2.0 * x  # the factor
'''


def hash_of(tmp_path: Path, name: str, text: str, settings: str = "lr: 0.001\n") -> str:
    """The hash of a checkout holding `pkg/mod.py` and `settings.yaml`."""
    root = tmp_path / name
    (root / "pkg").mkdir(parents=True)
    (root / "pkg" / "mod.py").write_text(text)
    (root / "settings.yaml").write_text(settings)
    return source_hash(root, ("pkg", "settings.yaml"))


def test_comments_docstrings_and_layout_do_not_change_the_hash(tmp_path: Path) -> None:
    base = hash_of(tmp_path, "base", MODULE)
    edited = (MODULE.replace('"""A module docstring."""', '"""Another text."""')
              .replace('"""Hidden width."""', '"""The width of every hidden layer."""')
              .replace('"""Doubles x."""', '"""Twice x,\n    on two lines."""')
              .replace("# the factor", "# why two: see the paper")
              .replace("return 2.0 * x", "return (\n        2.0 * x\n    )"))  # fmt: skip
    assert edited != MODULE
    assert hash_of(tmp_path, "edited", edited) == base


def test_code_file_names_and_other_files_change_the_hash(tmp_path: Path) -> None:
    base = hash_of(tmp_path, "base", MODULE)
    changed = {
        "constant": hash_of(tmp_path, "c", MODULE.replace("2.0 * x", "3.0 * x")),
        "default": hash_of(tmp_path, "d", MODULE.replace("= 64", "= 32")),
        "string value": hash_of(tmp_path, "s", MODULE + 'NAME = "a"\n'),
        "yaml": hash_of(tmp_path, "y", MODULE, settings="lr: 0.002\n"),
    }
    assert base not in changed.values() and len(set(changed.values())) == len(changed)
    renamed = tmp_path / "renamed"
    (renamed / "pkg").mkdir(parents=True)
    (renamed / "pkg" / "other.py").write_text(MODULE)
    (renamed / "settings.yaml").write_text("lr: 0.001\n")
    assert source_hash(renamed, ("pkg", "settings.yaml")) != base


def test_a_file_that_does_not_parse_counts_by_its_bytes(tmp_path: Path) -> None:
    broken = "def f(:\n    pass\n"
    assert hash_of(tmp_path, "a", broken) != hash_of(tmp_path, "b", broken + "# more\n")
