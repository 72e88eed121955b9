"""The README is a short guide whose tour runs as written and whose links resolve.

The fast checks: its length, its links, the headline markers, the policy snippet, that the tour
starts by activating the environment `make setup` builds, and `list`, `show` and `--help` of
every command of the tour. The whole tour, its block run by bash exactly as written (the
activation line first, then render, eval, inspect, table on suites/quick.yaml) in a temporary
directory laid out as a clone after `make setup`, takes minutes on a CPU, so it is marked slow.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_CHARS = 10_000
CLI = Path(sys.executable).parent / "perturbation-suite"


def _text() -> str:
    return README.read_text(encoding="utf-8")


def _block_after(marker: str, lang: str) -> str:
    """The fenced ```lang block that follows `marker` (blank lines in between allowed)."""
    match = re.search(re.escape(marker) + r"\s*```" + lang + r"\n(.*?)```", _text(), re.S)
    assert match, f"README.md has no ```{lang} block right after {marker}"
    return match.group(1)


ACTIVATE = "source .venv/bin/activate"


def _tour() -> list[list[str]]:
    """The tour's `perturbation-suite` commands, after its activation line."""
    lines = [line.split(" #", 1)[0].strip() for line in _block_after("<!-- tour -->", "bash")
             .splitlines()]  # fmt: skip
    lines = [line for line in lines if line]
    assert lines[0] == ACTIVATE, f"the tour starts with {lines[0]!r}, not {ACTIVATE!r}"
    commands = []
    for line in lines[1:]:
        argv = shlex.split(line)
        assert argv[0] == "perturbation-suite", line
        commands.append(argv)
    assert commands
    return commands


def _run(argv: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{CLI.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(
        [str(CLI), *argv[1:]], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, (
        f"{shlex.join(argv)} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    )
    return proc


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    """A directory to run the tour in: the repository's suites/, nothing else."""
    (tmp_path / "suites").symlink_to(ROOT / "suites", target_is_directory=True)
    return tmp_path


def test_readme_is_short() -> None:
    text = _text()
    assert len(text) <= MAX_CHARS, f"README.md has {len(text)} characters (at most {MAX_CHARS})"


def test_readme_links_resolve() -> None:
    text = _text()
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    assert targets
    missing = []
    for target in targets:
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # https:, mailto: and in-page anchors
        path = target.split("#", 1)[0]
        resolved = (ROOT / path).resolve()
        if not resolved.is_relative_to(ROOT) or not resolved.exists():
            missing.append(target)
    assert not missing, f"README.md links to paths that are not in the repository: {missing}"


def test_readme_points_nowhere_outside() -> None:
    text = _text()
    for bad in ("../", "/work/", "/home/", "/tmp/", "shared/"):
        assert bad not in text, f"README.md mentions {bad!r}"


def test_headline_markers() -> None:
    text = _text()
    start, end = text.find("<!-- headline:start -->"), text.find("<!-- headline:end -->")
    assert 0 <= start < end
    rows = [
        line
        for line in text[start:end].splitlines()
        if line.startswith("| ") and not line.startswith("| Axis")
    ]
    assert 1 <= len(rows) <= 10
    for needed in ("commit", "seed", "machine"):
        assert needed in text[start:end], needed


def test_policy_snippet_is_a_policy(tmp_path: Path) -> None:
    from bench.policies.protocol import Observation

    namespace: dict = {}
    exec(compile(_block_after("<!-- policy -->", "python"), "README.md", "exec"), namespace)
    sizes = {"third_person": (64, 64), "wrist": (64, 64)}
    policy = namespace["make_policy"](image_sizes=sizes, control_mode="pd_ee_delta_pos")
    assert isinstance(policy.name, str) and policy.needs_images is True
    policy.reset("PickCube-v1", "pick up the cube", 0)
    obs = Observation(
        images={k: np.zeros((*hw, 3), np.uint8) for k, hw in sizes.items()},
        proprio=np.zeros(18, np.float32),
        instruction="pick up the cube",
    )
    actions = policy.act(obs)
    assert actions.dtype == np.float32 and actions.ndim == 2 and actions.shape[1] == 4


def test_tour_commands_exist_and_quick_ones_run(workdir: Path) -> None:
    """`--help` of every command of the tour, and its `list` and `show` for real."""
    from bench.cli import build_parser

    parser = build_parser()
    tour = _tour()
    for argv in tour:
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args([argv[1], "--help"])
        assert exit_.value.code == 0, argv[1]
    quick = [argv for argv in tour if argv[1] in ("list", "show")]
    assert {argv[1] for argv in quick} == {"list", "show"}
    for argv in quick:
        out = _run(argv, workdir, timeout=120).stdout
        assert "PickCube-v1" in out, shlex.join(argv)


def test_the_tour_activates_what_make_setup_builds() -> None:
    """`make setup` makes `.venv` with the CLI in it; the README says to activate it before the
    first command, in the set-up block and on the tour's first line."""
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^VENV\s*:?=\s*\.venv\s*$", makefile, re.M)
    assert re.search(r"^setup:.*\$\(STAMP\)", makefile, re.M)
    assert "pip install -q -e '.[dev]'" in makefile  # installs the perturbation-suite script
    setup = re.search(r"## Set up\s*```bash\n(.*?)```", _text(), re.S)
    assert setup and ACTIVATE in setup.group(1)
    _tour()


def _without_the_cli(path: str) -> str:
    """PATH less the directory that holds this interpreter's `perturbation-suite`, so that only
    the tour's own activation line can put it there."""
    return os.pathsep.join(d for d in path.split(os.pathsep) if d and Path(d) != CLI.parent)


@pytest.mark.slow
def test_tour_runs_as_written(workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The tour's block, exactly as written, through bash in a directory laid out as a clone
    after `make setup` (suites/ and the `.venv` this test runs in), with no CLI on PATH until
    the block activates the environment and the default TensorBoard root; then what each
    command writes."""
    from bench.tracking import LOGDIR_ENV

    (workdir / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    assert (workdir / ".venv" / "bin" / "activate").is_file(), sys.prefix
    path = _without_the_cli(os.environ.get("PATH", ""))
    assert shutil.which("perturbation-suite", path=path) is None
    env = {k: v for k, v in os.environ.items() if k not in (LOGDIR_ENV, "VIRTUAL_ENV")}
    script = workdir / "tour.sh"
    script.write_text("set -euo pipefail\n" + _block_after("<!-- tour -->", "bash"))
    done = subprocess.run(["bash", str(script)], cwd=workdir, env=env | {"PATH": path},
                          capture_output=True, text=True, timeout=1800)  # fmt: skip
    assert done.returncode == 0, f"the tour exited {done.returncode}:\n{done.stderr[-3000:]}"
    tour = workdir / "results" / "tour"
    assert (tour / "camera.png").stat().st_size > 0
    assert (tour / "store.sqlite").exists()
    infos = sorted(p.parent.name.split("-")[0] for p in (tour / "eval").glob("*/eval_info.json"))
    assert infos == ["expert", "random"]
    assert list((tour / "recordings" / "random").glob("*.rrd"))
    for name in ("ablation_table.md", "ablation_table.csv", "ablation_table.tex"):
        assert (tour / name).stat().st_size > 0
    table = (tour / "ablation_table.md").read_text(encoding="utf-8")
    assert "expert" in table and "random" in table
    events = workdir / "runs" / "tensorboard" / "results" / "tour"  # where the README says
    assert {p.parent.parent.name for p in events.glob("*/eval/events.out.tfevents.*")} == {
        "expert",
        "random",
    }
