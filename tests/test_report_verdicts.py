"""Our Δ beside the ARPS report's, with a verdict per report row (bench.report.verdicts).

The store holds known outcomes per training seed; the expected Δ and p come from scipy's Welch
test on the per-seed rates and the report's Δ from the project's copy of the report's figures,
never from the code under test."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from scipy.stats import ttest_ind
from synthetic_store import fill_seeds, rate_string, records

from bench.report.output import make_table
from bench.report.reference import ROW_ORDER, load_reference
from bench.report.table import build_table
from bench.report.verdicts import (
    AGREES,
    NO_FIGURE,
    NOT_AT_SIZE,
    NOT_RESOLVED,
    NOT_RUN,
    OPPOSITE,
    WEAKER,
    OurDelta,
    table_limits,
    verdict_frame,
    verdict_of,
)
from bench.store import Store

N = 20  # episodes per cell and seed
# Per row: seed -> (in-domain successes, camera successes) of N each.
ROWS = {
    "default": {0: (18, 14), 1: (19, 15), 2: (18, 13)},
    "teacher_none": {0: (4, 2), 1: (5, 3), 2: (3, 2)},  # far below: agrees with the report
    "states_16": {0: (17, 12), 1: (19, 16), 2: (18, 14)},  # level: not resolved
    "layer_30": {0: (18, 20), 1: (19, 19), 2: (18, 20)},  # Total above: opposite
}
AXES = {"default": "default", "teacher_none": "teacher", "states_16": "state_capacity",
        "layer_30": "extraction_layer"}  # fmt: skip


def cells(in_dom: int, camera: int) -> dict:
    return {
        ("A", "in_domain", 0, "perturbed"): rate_string(in_dom, N),
        ("A", "camera", 3, "perturbed"): rate_string(camera, N),
        ("A", "camera", 3, "clean"): rate_string(N, N),
    }


@pytest.fixture
def table(tmp_path):
    store = Store(tmp_path / "results")
    rows = {name: (AXES[name], {s: cells(*k) for s, k in seeds.items()})
            for name, seeds in ROWS.items()}  # fmt: skip
    fill_seeds(store, rows)
    return build_table(store)


def welch(name: str, index: int) -> tuple[float, float]:
    """Expected Δ (points) and Welch p of row `name` vs default on measure `index`."""
    mine = [v[index] / N for v in ROWS[name].values()]
    base = [v[index] / N for v in ROWS["default"].values()]
    return 100 * (np.mean(mine) - np.mean(base)), float(ttest_ind(mine, base, equal_var=False)[1])


def line_of(frame: pd.DataFrame, key: str, measure: str) -> pd.Series:
    return frame[(frame["report_row"] == key) & (frame["measure"] == measure)].iloc[0]


def test_verdict_rules():
    """Each kind from its definition: the sign, the (adjusted) p and where the report's Δ lies
    against our interval (ours in fractions, the report's in points)."""
    ours = OurDelta(-0.3, -0.4, -0.2, 0.01, "welch", "s=3v3")  # -30 [-40, -20], significant
    assert verdict_of(-35.0, ours) == AGREES  # inside the interval
    assert verdict_of(-15.0, ours) == AGREES  # nearer 0 than all of it: larger here
    assert verdict_of(-63.3, ours) == WEAKER  # beyond it: the effect is here, smaller
    assert verdict_of(+5.0, ours) == OPPOSITE
    assert verdict_of(0.0, ours) == OPPOSITE
    unresolved = OurDelta(-0.3, -0.9, 0.3, 0.2, "welch", "s=3v3")  # [-90, +30]: holds 0
    assert verdict_of(-63.3, unresolved) == NOT_RESOLVED
    small = OurDelta(0.01, -0.05, 0.07, 0.7, "welch", "s=3v3")  # [-5, +7]: excludes -63.3
    assert verdict_of(-63.3, small) == NOT_AT_SIZE
    assert verdict_of(+3.0, small) == NOT_RESOLVED
    corrected = replace(ours, p_adjusted=0.09)  # raw p 0.01, not significant after correction
    assert verdict_of(-35.0, corrected) == NOT_RESOLVED
    assert verdict_of(-63.3, corrected) == NOT_AT_SIZE
    assert verdict_of(-63.3, replace(ours, p_value=float("nan"))) == NOT_RESOLVED  # seeds tie
    assert verdict_of(-63.3, None) == NOT_RUN
    assert verdict_of(None, ours) == NO_FIGURE


def test_every_report_row_gets_the_reports_delta_ours_and_a_verdict(table):
    frame = verdict_frame(table)
    published = load_reference()
    assert set(frame["report_row"]) == set(ROW_ORDER) - {"default"}
    none_total = line_of(frame, "teacher_none", "Total")
    expected_report = round(published["teacher_none"].total - published["default"].total, 1)
    assert none_total["report_delta"] == expected_report == -63.3
    d, p = welch("teacher_none", 1)
    assert none_total["delta"] == pytest.approx(d) and none_total["p_value"] == pytest.approx(p)
    assert none_total["verdict"] == AGREES and none_total["seeds"] == "s=3v3"
    d, p = welch("teacher_none", 0)
    in_dom = line_of(frame, "teacher_none", "in-domain")
    assert in_dom["delta"] == pytest.approx(d) and in_dom["verdict"] == AGREES
    assert line_of(frame, "states_16", "Total")["verdict"] == NOT_RESOLVED
    assert line_of(frame, "states_16", "Total")["detectable"] > 0
    assert line_of(frame, "layer_30", "Total")["verdict"] == OPPOSITE  # report: -10.6, ours above
    assert line_of(frame, "present_only", "Total")["verdict"] == NOT_RUN
    camera = line_of(frame, "teacher_none", "camera")
    assert camera["report_delta"] == round(
        published["teacher_none"].categories["camera"] - published["default"].categories["camera"],
        1,
    )


def test_table_reference_writes_the_comparison(tmp_path, table):
    store = Store(tmp_path / "results")  # the fixture's store, reopened by make_table
    store.close()
    report = make_table(tmp_path / "results", tmp_path / "out", reference=True)
    assert report.written.verdicts is not None
    md = (tmp_path / "out" / "ablation_reference.md").read_text()
    assert "| teacher_none | teacher_none | -7.3 |" in md and "-63.3" in md
    assert "not run here: " in md and "present_only" in md
    csv = pd.read_csv(tmp_path / "out" / "ablation_reference.csv")
    assert set(csv["verdict"]) >= {AGREES, OPPOSITE, NOT_RESOLVED, NOT_RUN}
    assert len(csv) == (len(ROW_ORDER) - 1) * 3  # in-domain, Total, camera per report row


def test_without_reference_no_comparison_is_written(tmp_path, table):
    report = make_table(tmp_path / "results", tmp_path / "out")
    assert report.written.verdicts is None
    assert not (tmp_path / "out" / "ablation_reference.md").exists()


def test_a_row_on_the_defaults_checkpoints_says_so(tmp_path):
    store = Store(tmp_path / "results")
    for name in ("default", "layer_1", "states_16"):
        for seed in (0, 1):
            ckpt = f"runs/train/{'states_16' if name == 'states_16' else 'default'}_s{seed}-k"
            config = {"axis": AXES.get(name, "extraction_layer"), "row": name, "seed": seed}
            run = store.ensure_run(name, config, ckpt, None, "suite-s", "commit-a")
            store.record_episodes(run, records(cells(15 + seed, 10)))
            store.set_status(run, "done")
    frame = verdict_frame(build_table(store))
    assert "the default's own checkpoints" in line_of(frame, "layer_1", "Total")["limits"]
    assert "own checkpoints" not in line_of(frame, "states_16", "Total")["limits"]
    assert line_of(frame, "layer_1", "Total")["delta"] == 0


def test_the_teacher_rows_and_the_image_size_limit_the_reading(tmp_path):
    """teacher_none says what it contrasts with; the suite's camera sizes are named."""
    suite = tmp_path / "suite.yaml"
    suite.write_text("cameras:\n  third_person: {width: 64, height: 64}\n"
                     "  wrist: {width: 64, height: 64}\n")  # fmt: skip
    store = Store(tmp_path / "results")
    rows = {name: (AXES[name], {s: cells(*k) for s, k in seeds.items()})
            for name, seeds in ROWS.items()}  # fmt: skip
    fill_seeds(store, rows, suite_path=suite)
    table = build_table(store)
    frame = verdict_frame(table)
    assert "not the report's claim about pretrained V-JEPA2" in line_of(
        frame, "teacher_none", "Total")["limits"]  # fmt: skip
    assert "images of 64 × 64 px (the suite's cameras)" in table_limits(table)


def test_the_page_is_one_family_adjusted_by_benjamini_hochberg(tmp_path, table):
    """Every cell with both figures is in the page's family; its p_adj is BH's (by hand: the
    i-th smallest of m times m / i, monotone from the top), the verdict follows p_adj, and the
    legend names the family's size."""
    frame = verdict_frame(table)
    family = frame[frame["in_family"]]
    both = frame["report_delta"].notna() & frame["delta"].notna() & frame["p_value"].notna()
    assert (frame["in_family"] == both).all() and len(family) == 9  # 3 rows x 3 measures
    raw = family["p_value"].to_numpy(dtype=float)
    order = np.argsort(raw)
    m = len(raw)
    scaled = raw[order] * m / np.arange(1, m + 1)
    expected = np.empty(m)
    expected[order] = np.minimum(np.minimum.accumulate(scaled[::-1])[::-1], 1)
    assert family["p_adjusted"].to_numpy(dtype=float) == pytest.approx(expected)
    for _, cell in family.iterrows():
        mine = OurDelta(cell["delta"] / 100, cell["ci_low"] / 100, cell["ci_high"] / 100,
                        cell["p_value"], cell["test"], cell["seeds"], cell["p_adjusted"])
        assert cell["verdict"] == verdict_of(cell["report_delta"], mine)
    report = make_table(tmp_path / "results", tmp_path / "out", reference=True)
    md = report.written.verdicts[0].read_text()
    assert f"Benjamini–Hochberg over the {m} cells of this page" in md
    teacher = line_of(frame, "teacher_none", "Total")
    assert f"p_adj={teacher['p_adjusted']:.2g}" in md


def test_a_broad_default_stands_for_the_report_default_and_rows_keep_their_report_row(tmp_path):
    """Rows as suites/ablations/broad_teachers.yaml writes them: each evaluation records its
    teacher and report_row; a recorded report_row wins over the name, the own-demo default maps
    to no verdict row, and the limits name the broad default's teacher."""
    store = Store(tmp_path / "results")
    rows = {  # name -> (axis, teacher, report_row, in-domain successes per seed)
        "default": ("default", "jepa-broad", None, (18, 19, 18)),
        "teacher_none": ("teacher", "none", None, (4, 5, 3)),
        "dino_corpus": ("teacher", "dino-broad", "teacher_dinov2", (17, 18, 16)),
        "teacher_jepa-mini": ("teacher", "jepa-mini", None, (15, 16, 14)),
    }
    for name, (axis, teacher, report_row, successes) in rows.items():
        for seed, k in enumerate(successes):
            config = {"axis": axis, "row": name, "seed": seed, "teacher": teacher,
                      "report_row": report_row}  # fmt: skip
            run_id = store.ensure_run(name, config, "expert", None, "suite-s", "commit-a")
            store.record_episodes(run_id, records(cells(k, k)))
            store.set_status(run_id, "done")
    table = build_table(store)
    verdicts = verdict_frame(table)
    ran = verdicts.dropna(subset=["row"]).groupby("report_row")["row"].first().to_dict()
    assert ran == {"teacher_none": "teacher_none", "teacher_dinov2": "dino_corpus"}
    none_limits = verdicts.loc[verdicts["row"] == "teacher_none", "limits"].iloc[0]
    assert "`jepa-broad` (pretrained on a corpus of the other built-in tasks" in none_limits
    assert any("default's teacher is the offline `jepa-broad`" in x for x in table_limits(table))
