"""The ablation table over a small store with known outcomes: every number, the files, the
published reference columns, and the clear handling of a missing default row or empty store."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest

from bench.cli import main
from bench.errors import UserError
from bench.report import build_table, make_table, write_table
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


def outcomes_of(run: str, select) -> list[str]:
    """Outcome characters of a run's episodes whose (task, category, level, arm) passes select,
    keyed by (variant id, arm) so two runs can be paired."""
    out = {}
    for (task, category, level, arm), chars in OUTCOMES[run][1].items():
        if select(task, category, level, arm):
            for i, o in enumerate(chars):
                out[(f"{task}/{category}/L{level}/{i:03d}", arm)] = o
    return out


def expected_cell(run, select):
    chars = list(outcomes_of(run, select).values())
    k, errors = chars.count("1"), chars.count("E")
    return len(chars), errors, k


def expected_pairs(run, select):
    mine, default = outcomes_of(run, select), outcomes_of("default", select)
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
    assert table.suite_hash == SUITE and table.notes == []
    store.set_status(table.runs["run_id"].iloc[1], "interrupted")
    assert build_table(store).notes == [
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
    assert "-30.0* [" in md and "p=0.0312" in md  # Δ in-domain avg of teacher_none
    assert "44.4 [18.9, 73.3] n=9 err=1" in md  # default light: the error is shown
    assert "## Matched clean control arm" in md and "camera (clean)" in md
    assert "published" not in md.lower()
    csv = pd.read_csv(written.csv)
    assert len(csv) == 4 * 9
    merged = csv.merge(table.cells, on=["run_id", "group", "column"], suffixes=("", "_t"))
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
    assert [p.name for p in written.plots] == ["ablation_categories.png", "ablation_levels.png"]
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
    assert table.default_run_id is None and table.deltas.empty
    assert any("no run named 'default'" in n for n in table.notes)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert "> note: no run named 'default'" in md
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    main_rows = [line for line in main.splitlines() if line.startswith("| teacher | teacher_none")]
    assert main_rows and all(" — |" in line for line in main_rows)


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
    }
    assert main(["benchmark", "table", "--rows", "3000", "--runs", "4"]) == 0
    printed = capsys.readouterr().out
    assert "3,000 synthetic episodes over 4 runs" in printed and "build_table" in printed


def test_many_runs_are_scanned_in_chunks_with_the_same_result(store, monkeypatch):
    import bench.report as report

    whole = build_table(store)
    monkeypatch.setattr(report, "MASK_BITS", 2)  # the default plus one other run per scan
    chunked = build_table(store)
    key = ["run_id", "group", "column"]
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
