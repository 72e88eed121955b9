"""The published ablation grid at `quick` rebuilds from its folder alone: its tables byte for
byte (the pooled headline, each seed set, the replication check and the README's generated
findings), its training curves, and the comparison with the ARPS report, with a verdict for
every report row (issues: the report's ablation table, point by point; verdicts a statistician
would sign)."""

from __future__ import annotations

import filecmp
import re
import shutil
from pathlib import Path

import pandas as pd

from bench.report.findings import BEGIN, END
from bench.report.output import make_replication
from bench.report.reference import ROW_ORDER
from bench.report.verdicts import AGREES, OPPOSITE, VERDICTS

FOLDER = Path(__file__).resolve().parents[1] / "results" / "arps-ablations-quick"
PAGES = ("ablation_table.md", "ablation_table.csv", "ablation_table.tex", "ablation_reference.md",
         "ablation_reference.csv")  # fmt: skip
COMMAND = ((0, 1, 2), (3, 4, 5))  # `table --seeds 0,1,2 --replicate 3,4,5 --reference`


def test_a_copy_rebuilds_every_page_and_the_readme_findings_without_training(tmp_path: Path):
    copy = tmp_path / "copy"
    shutil.copytree(FOLDER, copy)
    for generated in ("ablation_replication.md", "seeds_0_1_2", "seeds_3_4_5"):
        path = copy / generated
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    readme = copy / "README.md"
    text = readme.read_text()
    readme.write_text(text[: text.index(BEGIN)] + BEGIN + "\n" + text[text.index(END):])
    report = make_replication(copy, *COMMAND, reference=True)
    pages = [*PAGES, "ablation_replication.md", "ablation_replication.csv", "README.md"]
    pages += [f"seeds_{s}/{p}" for s in ("0_1_2", "3_4_5") for p in PAGES]
    for name in pages:
        assert filecmp.cmp(FOLDER / name, copy / name, shallow=False), name
    assert report.pooled.table.rows.set_index("name").loc["default", "n_runs"] == 6
    verdicts = pd.read_csv(copy / "ablation_reference.csv")
    assert set(verdicts["report_row"]) == set(ROW_ORDER) - {"default"}
    kinds = set(verdicts["verdict"])
    assert kinds <= set(VERDICTS) and {AGREES, OPPOSITE} <= kinds


def test_the_verdict_page_has_the_kinds_adjusted_p_and_its_family():
    md = (FOLDER / "ablation_reference.md").read_text()
    assert "not at the report's size" in md and "agrees" in md and "not resolved" in md
    family = re.search(r"Benjamini–Hochberg over the (\d+) cells of this page", md)
    assert family and int(family.group(1)) > 100
    assert "| teacher_none | teacher_none | -7.3 |" in md and "| -63.3 |" in md
    total = next(line for line in md.splitlines() if line.startswith("| teacher_none |"))
    assert re.search(r"p=[\d.e-]+ p_adj=[\d.e-]+ s=6v6", total)  # raw and adjusted side by side


def test_the_readme_leads_with_every_seed_pooled_and_quotes_no_figure_by_hand():
    """The generated findings come first and rest on six seeds where a row has six; states_16
    and states_128 are not called opposite there; the hand-written rest quotes no signed
    figure (a Δ of the store), so none can go stale."""
    text = (FOLDER / "README.md").read_text()
    begin, end = text.index(BEGIN), text.index(END)
    assert begin < text.index("## What is here")
    findings = text[begin:end]
    for row in ("states_16", "states_128"):
        line = next(line for line in findings.splitlines() if line.startswith(f"| {row} |"))
        assert line.split(" | ")[1] == "0–5" and "opposite" not in line
    assert "over seeds 0–5" in findings
    hand = text[:begin] + text[end:]
    assert not re.findall(r"(?<![\w.])[+−]\d+(\.\d+)?", hand)


def test_the_results_index_quotes_the_pooled_headline():
    index = (FOLDER.parents[1] / "docs" / "results.md").read_text()
    section = index.split("## results/arps-ablations-quick")[1].split("\n## ")[0]
    quoted = re.search(r"\+(\d+\.\d) points \[\+(\d+\.\d), \+(\d+\.\d)\]", section)
    assert quoted, section
    table = (FOLDER / "ablation_table.md").read_text()
    assert f"+{quoted.group(1)}* [+{quoted.group(2)}, +{quoted.group(3)}]" in table
