"""The ablation table over a small store with known outcomes: every number, the files, the
published reference columns, the comparison with the blind control, the statements of power, the
figures (rendered from twenty synthetic runs and measured), and the clear handling of a missing
default row or empty store."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from scipy.stats import binomtest

from bench.cli import main
from bench.core import stats
from bench.core.errors import UserError
from bench.core.vocabulary import CATEGORIES
from bench.report.output import make_table, write_table
from bench.report.plots import MAX_WIDTH_PX
from bench.report.table import build_table
from bench.store import EpisodeRecord, Store

SUITE = "suite-a"
# run -> (axis, {(task, category, level, arm): outcomes}); outcome "1" success, "0" failure,
# "E" error. Variant i of a cell has id <task>/<category>/L<level>/<i:03d> and seed i.
OUTCOMES = {
    "default": (
        "default",
        {
            ("A", "in_domain", 0, "perturbed"): "1111111100",
            ("B", "in_domain", 0, "perturbed"): "1111110000",
            ("A", "camera", 1, "perturbed"): "111111000000",
            ("A", "camera", 1, "clean"): "111111111100",
            ("A", "camera", 2, "perturbed"): "110000",
            ("A", "camera", 2, "clean"): "111111",
            ("A", "light", 1, "perturbed"): "1111E00000",
            ("A", "light", 1, "clean"): "1111111111",
        },
    ),
    "teacher_none": (
        "teacher",
        {
            ("A", "in_domain", 0, "perturbed"): "1100000000",
            ("B", "in_domain", 0, "perturbed"): "1111110000",
            ("A", "camera", 1, "perturbed"): "000000111111",
            ("A", "camera", 1, "clean"): "111111111111",
            ("A", "camera", 2, "perturbed"): "000000",
            ("A", "camera", 2, "clean"): "E11111",
            ("A", "light", 1, "perturbed"): "0000100000",
            ("A", "light", 1, "clean"): "1111111111",
        },
    ),
    "fast_wam": (
        "baseline",
        {
            ("A", "in_domain", 0, "perturbed"): "1111111111",
            ("B", "in_domain", 0, "perturbed"): "1111111111",
            ("A", "camera", 1, "perturbed"): "111111111111",
            ("A", "camera", 1, "clean"): "111111111111",
        },
    ),
    "oracle": (
        "reference",
        {
            ("A", "in_domain", 0, "perturbed"): "1111111111",
            ("B", "in_domain", 0, "perturbed"): "1111111111",
        },
    ),
}


def fill(store: Store, runs: dict, suite: str = SUITE) -> dict[str, str]:
    ids = {}
    for name, (axis, cells) in runs.items():
        ids[name] = store.ensure_run(name, {"axis": axis, "name": name}, "expert", None, suite)
        records = []
        for (task, category, level, arm), outcomes in cells.items():
            for i, o in enumerate(outcomes):
                success, error = (None, "boom") if o == "E" else (o == "1", None)
                vid = f"{task}/{category}/L{level}/{i:03d}"
                records.append(
                    EpisodeRecord(vid, arm, task, category, level, i, success, 5, 0.1, error)
                )
        store.record_episodes(ids[name], records)
        store.set_status(ids[name], "done")
    return ids


def outcomes_of(run: str, select, runs: dict = OUTCOMES) -> list[str]:
    """Outcome characters of a run's episodes whose (task, category, level, arm) passes select,
    keyed by (variant id, arm) so two runs can be paired."""
    out = {}
    for (task, category, level, arm), chars in runs[run][1].items():
        if select(task, category, level, arm):
            for i, o in enumerate(chars):
                out[(f"{task}/{category}/L{level}/{i:03d}", arm)] = o
    return out


def expected_cell(run, select):
    chars = list(outcomes_of(run, select).values())
    k, errors = chars.count("1"), chars.count("E")
    return len(chars), errors, k


def expected_pairs(run, select, reference="default", runs=OUTCOMES):
    mine, default = outcomes_of(run, select, runs), outcomes_of(reference, select, runs)
    pairs = [(mine[key], default[key]) for key in mine if key in default]
    pairs = [(a, b) for a, b in pairs if "E" not in (a, b)]
    return (
        len(pairs),
        sum(p == ("1", "1") for p in pairs),
        sum(p == ("1", "0") for p in pairs),
        sum(p == ("0", "1") for p in pairs),
    )


SELECTIONS = {
    ("in_domain", "A"): lambda t, c, lv, a: c == "in_domain" and t == "A",
    ("in_domain", "B"): lambda t, c, lv, a: c == "in_domain" and t == "B",
    ("in_domain", "average"): lambda t, c, lv, a: c == "in_domain",
    ("perturbed", "camera"): lambda t, c, lv, a: c == "camera" and a == "perturbed",
    ("perturbed", "light"): lambda t, c, lv, a: c == "light" and a == "perturbed",
    ("perturbed", "total"): lambda t, c, lv, a: c != "in_domain" and a == "perturbed",
    ("clean", "camera"): lambda t, c, lv, a: c == "camera" and a == "clean",
    ("clean", "light"): lambda t, c, lv, a: c == "light" and a == "clean",
    ("clean", "total"): lambda t, c, lv, a: c != "in_domain" and a == "clean",
}


def delta_of(table, name: str, group: str, column: str) -> pd.Series:
    d = table.deltas
    return d[(d["name"] == name) & (d["group"] == group) & (d["column"] == column)].iloc[0]


def other_notes(table) -> list[str]:
    """The table's notes less the power and ≈ blind statements under its sections, the note on
    a missing blind control (which every store without a `blind` run gets) and the note on the
    training seeds per row (which every table gets, first)."""
    under = {n for notes in table.section_notes.values() for n in notes}
    assert "training seed" in table.notes[0]
    return [n for n in table.notes[1:] if n not in under and "no run named 'blind'" not in n]


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "results")
    fill(s, OUTCOMES)
    return s


def test_rows_columns_and_order(store):
    table = build_table(store)
    assert list(table.runs["name"]) == ["default", "teacher_none", "fast_wam", "oracle"]
    assert list(table.runs["axis"]) == ["default", "teacher", "baseline", "reference"]
    assert table.tasks == ["A", "B"] and table.categories == ["camera", "light"]
    assert table.columns("in_domain") == ["A", "B", "average"]
    assert table.columns("perturbed") == ["camera", "light", "total"]
    assert table.suite_hash == SUITE and other_notes(table) == []
    store.set_status(table.runs["run_id"].iloc[1], "interrupted")
    assert other_notes(build_table(store)) == [
        f"run 'teacher_none' ({table.runs['run_id'].iloc[1]}) has status 'interrupted': partial"
    ]


def test_every_cell_matches_known_outcomes(store):
    table = build_table(store)
    cells = table.cells.set_index(["name", "group", "column"])
    assert len(cells) == 4 * 9
    for run in OUTCOMES:
        for (group, column), select in SELECTIONS.items():
            n, errors, k = expected_cell(run, select)
            cell = cells.loc[(run, group, column)]
            assert (cell["n_episodes"], cell["n_errors"], cell["n_success"]) == (n, errors, k)
            if n - errors == 0:
                assert cell["n_valid"] == 0 and np.isnan(cell["rate"]) and np.isnan(cell["ci_low"])
                continue
            ci = binomtest(k, n - errors).proportion_ci(method="wilson")
            assert cell["rate"] == pytest.approx(k / (n - errors))
            assert (cell["ci_low"], cell["ci_high"]) == pytest.approx((ci.low, ci.high))
    # A few by hand: errors are shown and left out of the denominator.
    assert cells.loc[("default", "in_domain", "average"), "rate"] == pytest.approx(14 / 20)
    light = cells.loc[("default", "perturbed", "light")]
    assert (light["n_episodes"], light["n_errors"], light["rate"]) == (10, 1, pytest.approx(4 / 9))
    assert cells.loc[("default", "perturbed", "total"), "rate"] == pytest.approx(12 / 27)
    assert cells.loc[("fast_wam", "perturbed", "light"), "n_episodes"] == 0


def test_deltas_are_paired_mcnemar_tests(store):
    table = build_table(store)
    deltas = table.deltas.set_index(["name", "group", "column"])
    assert "default" not in set(table.deltas["name"])
    for run in ("teacher_none", "fast_wam", "oracle"):
        for (group, column), select in SELECTIONS.items():
            n, both, only_run, only_default = expected_pairs(run, select)
            d = deltas.loc[(run, group, column)]
            assert (d["n_pairs"], d["both"], d["only_run"], d["only_default"]) == (
                n,
                both,
                only_run,
                only_default,
            )
            if n == 0:
                assert np.isnan(d["delta"]) and np.isnan(d["p_value"]) and not d["significant"]
                continue
            p = (
                binomtest(only_run, only_run + only_default).pvalue
                if only_run + only_default
                else 1
            )
            assert d["delta"] == pytest.approx((only_run - only_default) / n)
            assert d["p_value"] == pytest.approx(p)
            assert d["significant"] == (p < 0.05)
            assert d["delta_ci_low"] <= d["delta"] <= d["delta_ci_high"]
    # By hand: teacher_none loses six in-domain A episodes the default solved, gains none.
    avg = deltas.loc[("teacher_none", "in_domain", "average")]
    assert (avg["only_run"], avg["only_default"], avg["n_pairs"]) == (0, 6, 20)
    assert avg["delta"] == pytest.approx(-0.3) and avg["p_value"] == pytest.approx(0.03125)
    assert avg["significant"]
    total = deltas.loc[("teacher_none", "perturbed", "total")]
    # camera L1: 6 only-run, 6 only-default; L2: 2 only-default; light: the errored pair drops.
    assert (total["n_pairs"], total["only_run"], total["only_default"]) == (27, 6, 12)
    assert total["p_value"] == pytest.approx(binomtest(6, 18).pvalue)
    assert not total["significant"]


def test_levels_frame(store):
    levels = build_table(store).levels.set_index(["name", "category", "level"])
    assert levels.loc[("default", "camera", 1), "rate"] == pytest.approx(0.5)
    assert levels.loc[("default", "camera", 2), "rate"] == pytest.approx(2 / 6)
    assert levels.loc[("teacher_none", "light", 1), "n_success"] == 1


def test_files_written(store, tmp_path):
    table = build_table(store)
    written = write_table(table, tmp_path / "out", reference=False)
    md = written.markdown.read_text()
    assert "| default | default | 80.0 [49.0, 94.3] n=10 |" in md  # in-domain A
    # Δ in-domain avg of teacher_none: exact McNemar p = 2 / 2^6, and beside it Holm's over the
    # table's headline family (In-domain avg and Total of every row vs default), by hand.
    head = table.deltas[table.deltas["family"] == "headline"].dropna(subset=["p_value"])
    ordered = sorted(head["p_value"])
    holm = np.maximum.accumulate([p * (len(ordered) - i) for i, p in enumerate(ordered)])
    mine = delta_of(table, "teacher_none", "in_domain", "average")
    expected = min(1.0, holm[ordered.index(mine["p_value"])])
    assert mine["p_adjusted"] == pytest.approx(expected)
    star = "*" if expected < 0.05 else ""
    assert f"-30.0{star} [" in md and f"p=0.0312 p_adj={expected:.3g}" in md
    assert "44.4 [18.9, 73.3] n=9 err=1" in md  # default light: the error is shown
    assert "## Matched clean control arm" in md and "camera (clean)" in md
    assert "published" not in md.lower()
    csv = pd.read_csv(written.csv)
    assert len(csv) == 4 * 9
    merged = csv.merge(table.cells, on=["name", "group", "column"], suffixes=("", "_t"))
    assert np.allclose(merged["rate"], merged["rate_t"], equal_nan=True)
    assert (merged["n_errors"] == merged["n_errors_t"]).all()
    row = csv[(csv["name"] == "teacher_none") & (csv["column"] == "average")].iloc[0]
    assert row["p_value"] == pytest.approx(0.03125) and bool(row["significant"])
    tex = written.latex.read_text()
    for token in (
        r"\toprule",
        r"\midrule",
        r"\bottomrule",
        r"teacher\_none",
        r"$\Delta$",
        r"\multicolumn{9}{l}{\textit{teacher}}",
    ):
        assert token in tex
    assert [p.name for p in written.plots] == [
        "ablation_categories.png",
        "ablation_levels.png",
        "ablation_forest.png",
    ]
    for path in written.plots:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def test_reference_columns_are_published_figures(store, tmp_path):
    written = write_table(build_table(store), tmp_path / "out", reference=True)
    md = written.markdown.read_text()
    assert "not measurements of this project" in md
    section = md.split("## Beside published figures")[1]
    assert (
        "| default | ablations.default | 70.0 | 99.2 | 44.4 | 88.6 | 44.4 | 97.5 | 44.4 | 87.3 |"
        in section
    )
    assert "| fast_wam | libero_plus.Fast-WAM | 100.0 | 97.6 | 100.0 | 14.3 | — | 77.8 |" in section
    assert "| oracle | — |" in section
    csv = pd.read_csv(written.csv).set_index(["name", "group", "column"])
    assert csv.loc[("teacher_none", "perturbed", "total"), "published_rate"] == pytest.approx(0.24)
    assert csv.loc[("default", "in_domain", "average"), "published_rate"] == pytest.approx(0.992)
    assert math.isnan(csv.loc[("default", "clean", "camera"), "published_rate"])
    assert math.isnan(csv.loc[("oracle", "perturbed", "total"), "published_rate"])
    assert (
        "Published LIBERO" in written.latex.read_text() or "published" in written.latex.read_text()
    )


def test_missing_default_row_is_noted_and_deltas_empty(tmp_path):
    store = Store(tmp_path / "results")
    fill(store, {k: v for k, v in OUTCOMES.items() if k != "default"})
    table = build_table(store)
    assert table.default_name is None and table.deltas.empty
    assert any("no run named 'default'" in n for n in table.notes)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert "> note: does not apply here: no run named 'default'" in md
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    main_rows = [line for line in main.splitlines() if line.startswith("| teacher | teacher_none")]
    assert main_rows and all(" — |" in line for line in main_rows)


def test_notes_that_do_not_apply_are_one_short_line(tmp_path):
    """Two eval runs (no default, no blind row, too few episodes): one line for the missing rows,
    one for the power that is none; the Markdown opens with the short legend and explains
    `adhoc`."""
    store = Store(tmp_path / "results")
    tiny = {("A", "in_domain", 0, "perturbed"): "1111", ("A", "camera", 1, "perturbed"): "1100",
            ("A", "camera", 1, "clean"): "1111"}  # fmt: skip
    fill(store, {"expert": ("adhoc", tiny), "random": ("adhoc", {k: "0000" for k in tiny})})
    table = build_table(store)
    missing = [n for n in table.notes if "no run named" in n]
    assert missing == [
        "does not apply here: no run named 'default' (the Δ columns are empty); "
        "no run named 'blind' (no vs blind columns)"
    ]
    assert all(len(n) < 200 for n in table.notes[1:]), table.notes
    md = write_table(table, tmp_path / "out").markdown.read_text()
    legend = md.split("\n\n")[1]
    assert len(legend) < 600 and "docs/orchestration.md" in legend
    assert "Axis `adhoc`: a run of `eval`" in legend


def test_other_suites_and_duplicate_names_are_left_out_with_a_note(store):
    fill(store, {"default": OUTCOMES["oracle"]}, suite="suite-b")
    table = build_table(store)  # suite-b holds the most recently updated run
    assert table.suite_hash == "suite-b" and list(table.runs["name"]) == ["default"]
    assert any("other suites left out" in n for n in table.notes)
    table = build_table(store, suite_hash="suite-a")
    assert len(table.runs) == 4
    with pytest.raises(UserError, match="matches 2 suites"):
        build_table(store, suite_hash="suite")


def test_empty_store_and_missing_store_are_clear_errors(tmp_path, capsys):
    with pytest.raises(UserError, match="no results store at"):
        make_table(tmp_path / "none")
    empty = Store(tmp_path / "empty")
    with pytest.raises(UserError, match="holds no runs yet"):
        build_table(empty)
    empty.ensure_run("default", {}, "expert", None, SUITE)
    with pytest.raises(UserError, match="no recorded episodes yet"):
        build_table(empty)
    assert main(["table", "--results", str(tmp_path / "empty")]) == 2
    assert "no recorded episodes yet" in capsys.readouterr().err


def test_cli_table_and_benchmark(store, tmp_path, capsys):
    out = tmp_path / "cli-out"
    assert (
        main(["table", "--results", str(store.results_dir), "--out", str(out), "--reference"]) == 0
    )
    printed = capsys.readouterr().out
    assert "| default | default |" in printed and "Total published" in printed
    assert {p.name for p in out.iterdir()} >= {
        "ablation_table.md",
        "ablation_table.csv",
        "ablation_table.tex",
        "ablation_categories.png",
        "ablation_levels.png",
        "ablation_forest.png",
    }
    assert main(["benchmark", "table", "--rows", "3000", "--runs", "4"]) == 0
    printed = capsys.readouterr().out
    assert "3,000 synthetic episodes over 4 runs" in printed and "build_table" in printed


def test_many_runs_are_scanned_in_chunks_with_the_same_result(store, monkeypatch):
    import bench.report.table as report

    whole = build_table(store)
    monkeypatch.setattr(report, "MASK_BITS", 2)  # the default plus one other run per scan
    chunked = build_table(store)
    key = ["name", "group", "column"]
    pd.testing.assert_frame_equal(
        whole.cells.sort_values(key).reset_index(drop=True),
        chunked.cells.sort_values(key).reset_index(drop=True),
    )
    pd.testing.assert_frame_equal(
        whole.deltas.sort_values(key).reset_index(drop=True),
        chunked.deltas.sort_values(key).reset_index(drop=True),
    )


def test_episodes_with_different_seeds_are_not_paired(tmp_path):
    store = Store(tmp_path / "results")
    runs = {"default": "default", "layer_1": "extraction_layer"}
    ids = {n: store.ensure_run(n, {"axis": a}, "expert", None, SUITE) for n, a in runs.items()}
    for name, seed in (("default", 0), ("layer_1", 1)):
        store.record_episode(
            ids[name],
            EpisodeRecord(
                "A/noise/L1/000", "perturbed", "A", "noise", 1, seed, name == "default", 5, 0.1
            ),
        )
    deltas = build_table(store).deltas.set_index(["name", "group", "column"])
    assert deltas.loc[("layer_1", "perturbed", "noise"), "n_pairs"] == 0


# -- the blind control ---------------------------------------------------------------------------

BLIND = (
    "reference",
    {
        ("A", "in_domain", 0, "perturbed"): "1000000000",
        ("B", "in_domain", 0, "perturbed"): "1100000000",
        ("A", "camera", 1, "perturbed"): "000000000000",
        ("A", "camera", 1, "clean"): "111100000000",
        ("A", "camera", 2, "perturbed"): "000000",
        ("A", "camera", 2, "clean"): "110000",
        ("A", "light", 1, "perturbed"): "0000000000",
        ("A", "light", 1, "clean"): "1111100000",
    },
)
WITH_BLIND = {**OUTCOMES, "blind": BLIND}


@pytest.fixture
def blind_store(tmp_path):
    s = Store(tmp_path / "results")
    fill(s, WITH_BLIND)
    return s


def test_every_run_is_paired_with_the_blind_control(blind_store):
    table = build_table(blind_store)
    assert table.blind_name == "blind" and "blind" in set(table.runs["name"])
    blind = table.blind_deltas.set_index(["name", "group", "column"])
    assert set(table.blind_deltas["name"]) == {"default", "teacher_none", "fast_wam", "oracle"}
    for run in ("default", "teacher_none", "fast_wam", "oracle"):
        for (group, column), select in SELECTIONS.items():
            n, both, only_run, only_blind = expected_pairs(run, select, "blind", WITH_BLIND)
            d = blind.loc[(run, group, column)]
            assert (d["n_pairs"], d["both"], d["only_run"], d["only_blind"]) == (
                n,
                both,
                only_run,
                only_blind,
            )
            if n:
                p = (
                    binomtest(only_run, only_run + only_blind).pvalue
                    if only_run + only_blind
                    else 1
                )
                assert d["p_value"] == pytest.approx(p)
                assert d["delta"] == pytest.approx((only_run - only_blind) / n)
    # By hand, in-domain: default gains 7 + 4 pairs over blind and loses none (p = 2 / 2^11);
    # teacher_none gains 1 + 4 (p = 2 / 2^5 = 0.0625): not significantly above blind.
    default = blind.loc[("default", "in_domain", "average")]
    assert (default["only_run"], default["only_blind"]) == (11, 0)
    assert default["p_value"] == pytest.approx(2 / 2**11) and default["significant"]
    teacher = blind.loc[("teacher_none", "in_domain", "average")]
    assert (teacher["only_run"], teacher["only_blind"], teacher["n_pairs"]) == (5, 0, 20)
    assert teacher["p_value"] == pytest.approx(0.0625) and not teacher["significant"]
    assert table.near_blind == ["teacher_none"]
    # The Δ vs default still covers every other run, blind included.
    assert set(table.deltas["name"]) == {"teacher_none", "fast_wam", "oracle", "blind"}


def test_blind_columns_mark_and_note_in_every_output(blind_store, tmp_path):
    written = write_table(build_table(blind_store), tmp_path / "out")
    md = written.markdown.read_text()
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    header = main.strip().splitlines()[0]
    assert "| Δ In-domain avg | vs blind (in-domain) |" in header
    assert "| Δ Total | vs blind (Total) |" in header
    assert "| teacher | teacher_none (≈ blind) |" in main
    assert "| default | default |" in main and "| baseline | fast_wam |" in main
    assert "+25.0 [" in main and "p=0.0625" in main  # teacher_none vs blind, in-domain
    blind_row = next(line for line in main.splitlines() if line.startswith("| reference | blind |"))
    assert blind_row.count("| — |") >= 2  # no comparison of blind with itself
    note = next(line for line in main.splitlines() if line.startswith("- marked (≈ blind)"))
    assert note.endswith(": teacher_none")
    assert "no run named 'blind'" not in md
    csv = pd.read_csv(written.csv).set_index(["name", "group", "column"])
    row = csv.loc[("teacher_none", "in_domain", "average")]
    assert row["blind_p_value"] == pytest.approx(0.0625) and row["blind_only_blind"] == 0
    assert bool(row["near_blind"]) and not bool(
        csv.loc[("default", "in_domain", "A"), "near_blind"]
    )
    assert math.isnan(csv.loc[("blind", "in_domain", "average"), "blind_delta"])
    tex = written.latex.read_text()
    assert r"teacher\_none ($\approx$ blind)" in tex and "vs blind (in-domain)" in tex


def test_without_a_blind_run_the_columns_are_absent_and_noted(store, tmp_path):
    table = build_table(store)
    assert table.blind_name is None and table.blind_deltas.empty and table.near_blind == []
    assert any("no run named 'blind'" in n for n in table.notes)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert "vs blind (" not in md.split("## Success under perturbation")[1]
    assert "> note: does not apply here: no run named 'blind'" in md


def test_blind_pairs_without_a_default_run(tmp_path):
    store = Store(tmp_path / "results")
    fill(store, {k: v for k, v in WITH_BLIND.items() if k != "default"})
    table = build_table(store)
    assert table.deltas.empty and table.near_blind == ["teacher_none"]
    avg = table.blind_deltas.set_index(["name", "group", "column"])
    assert avg.loc[("fast_wam", "in_domain", "average"), "only_run"] == 17


def test_two_references_are_scanned_in_chunks_with_the_same_result(blind_store, monkeypatch):
    import bench.report.table as report

    whole = build_table(blind_store)
    monkeypatch.setattr(report, "MASK_BITS", 3)  # default, blind and one other run per scan
    chunked = build_table(blind_store)
    key = ["name", "group", "column"]
    for frame in ("cells", "deltas", "blind_deltas"):
        pd.testing.assert_frame_equal(
            getattr(whole, frame).sort_values(key).reset_index(drop=True),
            getattr(chunked, frame).sort_values(key).reset_index(drop=True),
        )
    assert chunked.near_blind == whole.near_blind and chunked.notes == whole.notes


# -- power ---------------------------------------------------------------------------------------


def test_power_is_stated_under_each_section(store, tmp_path):
    table = build_table(store)
    total = next(n for n in table.section_notes["perturbed"] if n.startswith("power, Total:"))
    # Δ Total pairs: teacher_none 27 (6 + 12 discordant), fast_wam 12 (6 + 0), oracle none.
    psi = (6 + 12 + 6) / (27 + 12)
    d_median, d_smallest = stats.detectable_paired_difference([19.5, 12], psi)
    assert f"±{100 * d_median:.1f} pp at the median n = 19.5 matched pairs" in total
    assert f"({100 * d_smallest:.1f}" not in total and f"±{100 * d_smallest:.1f} pp" in total
    assert f"ψ = {psi:.2f}" in total and "Connor 1987" in total
    # In-domain: 20 pairs at psi = 0.3 would need d = 0.32 > psi: no difference reaches power.
    # A power figure of "none" is one short line, not a statement.
    in_domain = next(n for n in table.section_notes["perturbed"] if n.startswith("power: none"))
    assert in_domain.endswith(": In-domain avg at n = 20 matched pairs per run")
    assert len(in_domain) < 150 and "Connor" not in in_domain
    assert [n for n in table.section_notes["clean"] if "Total (clean)" in n]
    assert all(n in table.notes for notes in table.section_notes.values() for n in notes)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    assert f"- {total}" in main and f"- {in_domain}" in main
    assert "> note: power" not in md  # printed under its section, not on top


def test_power_without_pairs_states_its_assumption(tmp_path):
    store = Store(tmp_path / "results")
    fill(store, {k: v for k, v in OUTCOMES.items() if k != "default"})
    notes = build_table(store).section_notes["perturbed"]
    in_domain = next(n for n in notes if "In-domain avg:" in n)
    d = float(stats.detectable_paired_difference(20, 0.5))
    assert f"±{100 * d:.1f} pp at n = 20 valid episodes per run" in in_domain
    assert "worst case ψ = 0.5 assumed" in in_domain


# -- figures -------------------------------------------------------------------------------------

MANY_RUNS = [
    ("default", "default"),
    ("teacher_none", "teacher"),
    ("teacher_vggt", "teacher"),
    ("teacher_dinov2", "teacher"),
    ("states_16", "state_capacity"),
    ("states_64", "state_capacity"),
    ("states_128", "state_capacity"),
    ("layer_1", "extraction_layer"),
    ("layer_30", "extraction_layer"),
    ("present_only", "future_target"),
    ("near_future_only", "future_target"),
    ("delta_only", "state_loss"),
    ("absolute_only", "state_loss"),
    ("detach_video", "gradient"),
    ("no_video_loss", "objective"),
    ("jepa_dense", "interface"),
    ("fast_wam", "baseline"),
    ("oracle", "reference"),
    ("conv_bc", "reference"),
    ("blind", "reference"),
]


def synthetic_runs(per_cell: int = 4, seed: int = 0) -> dict:
    """Twenty runs in the format of OUTCOMES: two tasks, the seven report categories at five
    levels and both arms, seeded random outcomes (about 1 % errors) that fall with the level."""
    rng = np.random.default_rng(seed)

    def draw(p: float, n: int) -> str:
        u, e = rng.random(n), rng.random(n)
        return "".join(
            "E" if ei < 0.01 else ("1" if ui < p else "0") for ui, ei in zip(u, e, strict=True)
        )

    runs = {}
    for name, axis in MANY_RUNS:
        base = {"default": 0.85, "blind": 0.3}.get(name, rng.uniform(0.35, 0.9))
        cells = {}
        for task in ("A", "B"):
            cells[(task, "in_domain", 0, "perturbed")] = draw(min(1.0, base + 0.1), 20)
            for c, category in enumerate(CATEGORIES):
                for level in range(1, 6):
                    p = max(0.02, base - 0.06 * level - 0.03 * c)
                    cells[(task, category, level, "perturbed")] = draw(p, per_cell)
                    cells[(task, category, level, "clean")] = draw(base, per_cell)
        runs[name] = (axis, cells)
    return runs


def test_figures_of_twenty_runs_fit_a_laptop_screen(tmp_path):
    store = Store(tmp_path / "results")
    fill(store, synthetic_runs())
    table = build_table(store)
    assert len(table.runs) == 20 and len(table.categories) == 7
    written = write_table(table, tmp_path / "out")
    assert [p.name for p in written.plots] == [
        "ablation_categories.png",
        "ablation_levels.png",
        "ablation_forest.png",
    ]
    for path in written.plots:
        with Image.open(path) as image:
            width, height = image.size
        assert 800 <= width <= MAX_WIDTH_PX, (path.name, width)
        assert 400 <= height <= 1600, (path.name, height)
        assert path.stat().st_size > 50_000  # drawn, not an empty canvas


def test_figures_without_default_or_categories_are_still_written(tmp_path):
    store = Store(tmp_path / "results")
    in_domain_only = {
        name: (axis, {k: v for k, v in cells.items() if k[1] == "in_domain"})
        for name, (axis, cells) in OUTCOMES.items()
        if name != "default"
    }
    fill(store, in_domain_only)
    written = write_table(build_table(store), tmp_path / "out")
    assert len(written.plots) == 3
    for path in written.plots:
        with Image.open(path) as image:
            assert image.width <= MAX_WIDTH_PX
