"""Training curves in published folders: `publish` keeps each trained run's metrics.jsonl,
`table` draws the figure from them, and a folder without curves gets no figure."""

from __future__ import annotations

import filecmp
import json
from pathlib import Path

import pytest
from synthetic import NORMALIZATION, SyntheticWindows
from test_publish import grid_results
from test_train import tiny_cfg

from bench.cli import main
from bench.report.curves import FIGURE, find_curves
from bench.report.publish import publish
from bench.training.trainer import fit

REPO = Path(__file__).resolve().parents[1]


def test_publish_keeps_the_curves_and_table_draws_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = grid_results(tmp_path)  # run default s0 evaluated runs/train/default_s0-0123
    checkpoint = tmp_path / "machine" / "runs" / "train" / "default_s0-0123"
    fit(tiny_cfg(steps=6, log_every=2), SyntheticWindows(n=12, size=32), checkpoint,
        NORMALIZATION, progress=False)  # fmt: skip
    out = tmp_path / "published"
    assert main(["publish", "--results", str(results), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    (copy,) = sorted((out / "curves").iterdir())
    assert (
        copy.name.startswith("default_s0-")
        and copy.read_bytes() == (checkpoint / "metrics.jsonl").read_bytes()
    )
    assert (out / FIGURE).is_file() and f"wrote training curves of 1 runs (1 rows) in {out}" in said
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["curves"] == [f"curves/{copy.name}"]
    assert f"[{FIGURE}]({FIGURE})" in (out / "PROVENANCE.md").read_text()
    (curve,) = find_curves(out)
    assert (curve.row, curve.seed, [r["step"] for r in curve.rows]) == ("default", 0, [2, 4, 6])
    # On a fresh clone (no checkpoint), the figure rebuilds from the folder alone.
    checkpoint.joinpath("metrics.jsonl").unlink()
    (out / FIGURE).unlink()
    assert main(["table", "--results", str(out)]) == 0
    assert (out / FIGURE).is_file()


def test_a_folder_without_curves_gets_no_figure_and_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "published"
    publish(grid_results(tmp_path), out)
    assert not (out / "curves").exists()
    assert "- **Training curves:** none" in (out / "PROVENANCE.md").read_text()
    assert main(["table", "--results", str(out)]) == 0
    assert "note: no training curves" in capsys.readouterr().out
    assert not (out / FIGURE).exists()


PUBLISHED = [
    "embedded-default",
    "bf16-quick",
    "pullcube-goal-unseen-quick",
    "second-task-screen/pick",
]


@pytest.mark.parametrize("name", PUBLISHED)
def test_the_published_tables_rebuild_byte_for_byte(tmp_path: Path, name: str) -> None:
    folder = REPO / "results" / name
    assert main(["table", "--results", str(folder), "--out", str(tmp_path)]) == 0
    for table in ("ablation_table.md", "ablation_table.csv", "ablation_table.tex"):
        assert filecmp.cmp(folder / table, tmp_path / table, shallow=False), table
    # the curves come from the folder's curves/ where it has them; else there is no figure
    assert (tmp_path / FIGURE).exists() == (folder / "curves").is_dir()


def test_the_published_grid_draws_one_panel_per_row_in_the_tables_order(tmp_path: Path) -> None:
    """A grid's rows each get a panel (20 rows in one axes share ten colours), ordered as the
    ablation table orders its rows, the default first."""
    from matplotlib.image import imread

    from bench.report.curves import _row_order, draw

    folder = REPO / "results" / "arps-ablations-quick"
    curves = find_curves(folder)
    order = _row_order(curves)
    assert order[0] == "default" and len(order) == len({c.row for c in curves}) >= 10
    table_rows = [line.split(" | ")[1] for line in
                  (folder / "ablation_table.md").read_text().splitlines()
                  if line.startswith("| ") and " | " in line[2:]]  # fmt: skip
    assert order == [row for row in table_rows if row in order][: len(order)]
    height, width, _ = imread(draw(curves, tmp_path / FIGURE)).shape
    assert height > 600 and width > 1200  # panels in rows of five, not two axes
