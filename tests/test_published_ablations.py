"""The published ablation grid at `quick` rebuilds from its folder alone: its table byte for byte,
its training curves, and the comparison with the ARPS report, with a verdict for every report
row (issue: the report's ablation table, point by point)."""

from __future__ import annotations

import filecmp
import shutil
from pathlib import Path

import pandas as pd

from bench.cli import main
from bench.report.reference import ROW_ORDER
from bench.report.verdicts import AGREES, NO_FIGURE, NOT_RESOLVED, NOT_RUN, OPPOSITE

FOLDER = Path(__file__).resolve().parents[1] / "results" / "arps-ablations-quick"


def test_a_copy_rebuilds_the_table_and_the_reference_without_training(tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(FOLDER, copy)
    out = tmp_path / "out"
    assert main(["table", "--results", str(copy), "--out", str(out), "--reference"]) == 0
    for name in ("ablation_table.md", "ablation_table.csv", "ablation_table.tex",
                 "ablation_reference.md", "ablation_reference.csv"):  # fmt: skip
        assert filecmp.cmp(FOLDER / name, out / name, shallow=False), name
    assert (out / "ablation_curves.png").is_file()  # from the folder's curves/, no checkpoint
    md = (out / "ablation_reference.md").read_text()
    assert "| teacher_none | teacher_none | -7.3 |" in md and "| -63.3 |" in md
    verdicts = pd.read_csv(out / "ablation_reference.csv")
    assert set(verdicts["report_row"]) == set(ROW_ORDER) - {"default"}
    assert set(verdicts["verdict"]) <= {AGREES, OPPOSITE, NOT_RESOLVED, NOT_RUN, NO_FIGURE}
    assert {AGREES, OPPOSITE} <= set(verdicts["verdict"])  # this grid has both
