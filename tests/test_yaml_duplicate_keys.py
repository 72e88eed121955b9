"""Duplicate YAML keys in suites, grids and profiles are refused, naming the file, key and lines.

Plain YAML keeps the last of two equal keys, so a suite with two `PickCube-v1:` entries used to
lose one task silently. Every config goes through
`bench.core.schema.read_yaml`, which now refuses it.
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

from bench.cli import main
from bench.core.errors import ConfigError, DuplicateKeyError, UserError
from bench.core.schema import read_yaml
from bench.orchestrate.grid import load_grid
from bench.suite import load_suite
from bench.training.profiles import load_profile

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "suites" / "quick.yaml"


def line_of(text: str, needle: str, occurrence: int = 1) -> int:
    """1-based line of the `occurrence`-th line that starts (after indentation) with `needle`."""
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if line.strip().startswith(needle)]
    return hits[occurrence - 1]


@pytest.fixture
def suite_with_two_pickcubes(tmp_path: Path) -> tuple[Path, int, int]:
    """The quick suite with a second `PickCube-v1:` task; returns (path, first line, second)."""
    text = QUICK.read_text()
    at = text.index("  PushCube-v1:")
    text = text[:at] + "  PickCube-v1:\n    instruction: a second definition\n" + text[at:]
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    return path, line_of(text, "PickCube-v1:"), line_of(text, "PickCube-v1:", 2)


@pytest.fixture
def grid_with_two_demos(tmp_path: Path) -> tuple[Path, int, int]:
    text = textwrap.dedent(
        """\
        suite: suites/quick.yaml
        demos: {episodes_per_task: {quick: 2}}
        defaults: {interface: arps, teacher: jepa-mini, num_state_tokens: 32}
        axes: {}
        demos: {episodes_per_task: {quick: 3}}
        """
    )
    path = tmp_path / "grid.yaml"
    path.write_text(text)
    return path, 2, 5


@pytest.fixture
def profile_with_two_batch_sizes(tmp_path: Path) -> tuple[Path, int, int]:
    text = "description: tiny\nmodel:\n  width: 32\ntrain:\n  batch_size: 16\n  lr: 1.0e-3\n"
    path = tmp_path / "profile.yaml"
    path.write_text(text + "  batch_size: 8\n")
    return path, 5, 7


def check_message(message: str, path: Path, key: str, field: str, first: int, second: int) -> None:
    assert message.startswith(f"{path}:{second}: "), message
    assert f"{field}: duplicate key '{key}' (first at line {first})" in message, message


def test_suite_duplicate_task_is_refused_with_both_lines(suite_with_two_pickcubes) -> None:
    path, first, second = suite_with_two_pickcubes
    with pytest.raises(DuplicateKeyError) as info:
        load_suite(path)
    err = info.value
    assert isinstance(err, ConfigError) and isinstance(err, UserError)  # the CLI's exit 2
    assert (err.file, err.key) == (str(path), "PickCube-v1")
    assert (err.line, err.first_line) == (second, first)
    check_message(str(err), path, "PickCube-v1", "tasks", first, second)


def test_cli_exits_2_on_duplicate_suite_key(suite_with_two_pickcubes, capsys) -> None:
    path, first, second = suite_with_two_pickcubes
    assert main(["list", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    check_message(captured.err.removeprefix("error: "), path, "PickCube-v1", "tasks", first, second)


def test_grid_duplicate_key_is_refused(grid_with_two_demos, tmp_path: Path, capsys) -> None:
    path, first, second = grid_with_two_demos
    with pytest.raises(DuplicateKeyError, match=re.escape(f"{path}:{second}: ")):
        load_grid(path)
    assert main(["run", str(path), "--dry-run", "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}:{second}: duplicate key 'demos' (first at line {first})")


def test_profile_duplicate_key_is_refused(profile_with_two_batch_sizes, capsys) -> None:
    path, first, second = profile_with_two_batch_sizes
    with pytest.raises(DuplicateKeyError) as info:
        load_profile(path)
    check_message(str(info.value), path, "batch_size", "train", first, second)
    assert main(["latency", "--profile", str(path)]) == 2
    err = capsys.readouterr().err.removeprefix("error: ")
    check_message(err, path, "batch_size", "train", first, second)


def test_duplicates_are_found_at_any_depth_and_the_first_in_the_file_is_named(
    tmp_path: Path,
) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text("a:\n  levels:\n  - {level: 1, x: 1}\n  - level: 2\n    level: 3\nb: 1\nb: 2\n")
    with pytest.raises(DuplicateKeyError) as info:
        read_yaml(path)
    assert str(info.value) == f"{path}:5: a.levels[1]: duplicate key 'level' (first at line 4)"


def test_merge_keys_may_be_overridden_and_equal_keys_elsewhere_are_fine(tmp_path: Path) -> None:
    path = tmp_path / "merge.yaml"
    path.write_text("base: &b {x: 1, y: 2}\nover:\n  <<: *b\n  x: 3\nother: {x: 1}\n")
    data = read_yaml(path)
    assert data == {"base": {"x": 1, "y": 2}, "over": {"x": 3, "y": 2}, "other": {"x": 1}}


def test_keys_compare_as_values(tmp_path: Path) -> None:
    path = tmp_path / "ints.yaml"
    path.write_text("levels:\n  1: a\n  0x1: b\n")
    with pytest.raises(DuplicateKeyError, match=r":3: levels: duplicate key 1 \(first at line 2\)"):
        read_yaml(path)


def test_shipped_configs_still_load() -> None:
    for path in [*ROOT.glob("suites/*.yaml"), *ROOT.glob("suites/*/*.yaml")]:
        read_yaml(path)
