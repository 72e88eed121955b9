"""The project's copy of the report's figures and the mapping of our row names onto them."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from bench.core.errors import ConfigError, UserError
from bench.orchestrate.grid import load_grid
from bench.report.reference import (
    REFERENCE_PATH,
    ROW_ORDER,
    load_reference,
    published_for,
    published_row_name,
)

ROOT = Path(__file__).resolve().parents[1]


def test_every_published_row_loads_with_the_reports_numbers():
    rows = load_reference()
    assert set(rows) == set(ROW_ORDER)
    assert rows["default"].total == 87.3 and rows["default"].in_domain_average == 99.2
    assert rows["default"].categories["camera"] == 88.6
    assert rows["teacher_dinov2"].categories == {
        "camera": 27.9,
        "robot": 43.5,
        "language": 71.9,
        "light": 88.2,
        "background": 44.3,
        "noise": 39.7,
        "layout": 62.5,
    }
    assert rows["teacher_none"].total == 24.0
    assert rows["no_video_loss"].in_domain_average is None  # Table 9 gives LIBERO-Plus only
    assert rows["jepa_dense"].total == 76.8
    assert rows["fast_wam"].source == "libero_plus.Fast-WAM"
    assert (rows["fast_wam"].total, rows["fast_wam"].in_domain_average) == (48.1, 97.6)
    assert rows["fast_wam"].categories["camera"] == 14.3


@pytest.mark.parametrize(
    "ours,published",
    [
        ("default", "default"),
        ("teacher_jepa-mini", "default"),
        ("teacher_vjepa2", "default"),
        ("teacher_dino-mini", "teacher_dinov2"),
        ("teacher_dinov2", "teacher_dinov2"),
        ("teacher_geom-mini", "teacher_vggt"),
        ("teacher_vggt", "teacher_vggt"),
        ("teacher_none", "teacher_none"),
        ("states_16", "states_16"),
        ("states_32", "default"),
        ("layer_15", "default"),
        ("layer_30", "layer_30"),
        ("layer_last", "layer_30"),
        ("jepa_dense", "jepa_dense"),
        ("fast_wam", "fast_wam"),
        ("oracle", None),
        ("teacher_pixels", None),
        ("states_8", None),
    ],
)
def test_row_name_mapping(ours, published):
    assert published_row_name(ours) == published
    row = published_for(ours, load_reference())
    assert (row is None) == (published is None)


def test_every_report_row_of_the_ablation_grid_maps_to_that_row():
    """A grid row that names the report row it stands in for (`report_row`) sits beside that row
    in `table --reference`: the name mapping and the grid file agree."""
    grid = load_grid(ROOT / "suites" / "ablations" / "arps.yaml")
    declared = {row.name: row.report_row for row in grid.rows() if row.report_row}
    assert declared  # the grid declares some (offline teachers, layer `last`)
    assert {name: published_row_name(name) for name in declared} == declared


def test_bad_reference_file_names_file_and_field(tmp_path):
    bad = tmp_path / "ref.yaml"
    data = yaml.safe_load(REFERENCE_PATH.read_text())
    data["ablations"]["states_16"]["libero_plus"]["camera"] = "eighty"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_reference(bad)
    assert err.value.field == "ablations.states_16.libero_plus.camera"
    assert str(bad) in str(err.value) and "a number" in str(err.value)
    del data["libero_plus"]
    data["ablations"]["states_16"]["libero_plus"]["camera"] = 80.3
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="libero_plus"):
        load_reference(bad)
    with pytest.raises(UserError, match="published figures not found"):
        load_reference(tmp_path / "missing.yaml")


@pytest.mark.parametrize(
    ("rows", "against", "says"),
    [
        (("oracle", "expert_like"), None, "rows: expert_like, oracle); none of them is named"),
        (("teacher_none", "fast_wam"), None, "the report's figures for teacher_none, fast_wam"),
        (("default", "teacher_none"), "teacher_none", "--against teacher_none compares with"),
    ],
    ids=["no-report-row", "no-default", "against"],
)
def test_table_reference_says_why_it_wrote_no_verdicts(
    rows, against, says, tmp_path, capsys
) -> None:
    """`table --reference` writes ablation_reference.{md,csv} only beside a `default` row and
    Δ vs it; otherwise one note says why, and nothing is written in their place."""
    from test_report import OUTCOMES, fill

    from bench.cli import main
    from bench.store import Store

    outcomes = {name: OUTCOMES.get(name, OUTCOMES["oracle"]) for name in rows}
    fill(Store(tmp_path / "results"), outcomes)
    argv = ["table", "--results", str(tmp_path / "results"), "--reference"]
    assert main(argv + (["--against", against] if against else [])) == 0
    out = capsys.readouterr().out
    (note,) = [line for line in out.splitlines() if "ablation_reference" in line]
    assert note.startswith("note: --reference wrote no ablation_reference.{md,csv}: ")
    assert says in note, note
    assert not list((tmp_path / "results").glob("ablation_reference.*"))


def test_table_reference_writes_the_verdicts_beside_a_default_row(tmp_path, capsys) -> None:
    from test_report import OUTCOMES, fill

    from bench.cli import main
    from bench.store import Store

    fill(Store(tmp_path / "results"), OUTCOMES)
    assert main(["table", "--results", str(tmp_path / "results"), "--reference"]) == 0
    assert "wrote no ablation_reference" not in capsys.readouterr().out
    assert (tmp_path / "results" / "ablation_reference.md").stat().st_size > 0
