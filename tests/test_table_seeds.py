"""The ablation table with the training seed as the unit: rows of several seeds pool into one
cell (mean of per-seed rates, Student-t interval), Δ is Welch's test over per-seed rates, rows
with one run fall back to checkpoint comparisons and say so, reruns of a (row, seed) are listed,
the power note rests on the between-seed SD, and the figures show every seed. Expected values
come from the outcome strings and scipy, never from the code under test."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest, sem, ttest_ind
from scipy.stats import t as t_dist
from synthetic_store import fill_seeds, in_domain, rate_string

import bench.report.plots as plots
from bench.core.errors import UserError
from bench.report.output import write_table
from bench.report.table import build_table
from bench.store import Store

N = 20  # in-domain episodes per seed
# Per seed, successes of N in-domain episodes of task A.
DEFAULT = {0: 12, 1: 14, 2: 16}
BLIND = {0: 2, 1: 3, 2: 1}
# Episode-level pairs say teacher_none is worse than the default (McNemar p < 0.05 pooled over
# the seed pairs); its seeds disagree too much for the seed-level test to say so.
TEACHER = {0: 4, 1: 15, 2: 6}


def seeded_rows() -> dict:
    return {
        "default": ("default", in_domain({s: (k, N) for s, k in DEFAULT.items()})),
        "teacher_none": ("teacher", in_domain({s: (k, N) for s, k in TEACHER.items()})),
        "blind": ("reference", in_domain({s: (k, N) for s, k in BLIND.items()})),
        "oracle": ("reference", in_domain({None: (N, N)})),
    }


def rates(successes: dict[int, int]) -> np.ndarray:
    return np.array([k / N for k in successes.values()])


@pytest.fixture
def seeded(tmp_path):
    store = Store(tmp_path / "results")
    fill_seeds(store, seeded_rows())
    return store


def cell(table, name, group="in_domain", column="average"):
    return table.cells.set_index(["name", "group", "column"]).loc[(name, group, column)]


def delta(frame, name, group="in_domain", column="average"):
    return frame.set_index(["name", "group", "column"]).loc[(name, group, column)]


def test_three_seeds_make_one_row_with_the_mean_and_a_t_interval(seeded, tmp_path):
    table = build_table(seeded)
    assert list(table.rows["name"]) == ["default", "teacher_none", "blind", "oracle"]
    assert list(table.rows["n_runs"]) == [3, 3, 3, 1]
    assert len(table.runs) == 10 and set(table.runs["seed"].dropna()) == {0, 1, 2}
    r = rates(DEFAULT)
    c = cell(table, "default")
    assert c["n_seeds"] == 3 and c["n_valid"] == 3 * N and c["interval"] == "t"
    assert c["rate"] == pytest.approx(r.mean())
    expected = t_dist.interval(0.95, 2, loc=r.mean(), scale=sem(r))
    assert 0 < expected[0] and expected[1] < 1  # inside [0, 1]: nothing clipped
    assert (c["ci_low"], c["ci_high"]) == pytest.approx(expected)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    low, high = (100 * v for v in expected)
    assert f"| default | default | {100 * r.mean():.1f} [{low:.1f}, {high:.1f}] s=3 n=60 |" in md
    oracle = cell(table, "oracle")  # one run: the pooled rate with its Wilson interval
    wilson = binomtest(N, N).proportion_ci(method="wilson")
    assert oracle["interval"] == "wilson" and oracle["n_seeds"] == 1
    assert (oracle["ci_low"], oracle["ci_high"]) == pytest.approx((wilson.low, wilson.high))


def test_disagreeing_seeds_give_a_wider_interval_than_pooled_episodes(tmp_path):
    store = Store(tmp_path / "results")
    fill_seeds(store, {"default": ("default", in_domain({0: (4, N), 1: (16, N)}))})
    c = cell(build_table(store), "default")
    r = np.array([0.2, 0.8])
    assert c["rate"] == pytest.approx(0.5) and c["pooled_rate"] == pytest.approx(0.5)
    assert (c["t_low"], c["t_high"]) == pytest.approx(
        t_dist.interval(0.95, 1, loc=r.mean(), scale=sem(r))
    )
    wilson = binomtest(20, 40).proportion_ci(method="wilson")
    assert (c["wilson_low"], c["wilson_high"]) == pytest.approx((wilson.low, wilson.high))
    assert c["ci_high"] - c["ci_low"] > wilson.high - wilson.low
    assert 0 <= c["ci_low"] and c["ci_high"] <= 1  # clipped to what a rate can be


def test_delta_is_welch_over_seeds_and_the_stars_follow_it(seeded, tmp_path):
    table = build_table(seeded)
    d = delta(table.deltas, "teacher_none")
    a, b = rates(TEACHER), rates(DEFAULT)
    ref = ttest_ind(a, b, equal_var=False)
    ci = ref.confidence_interval()
    assert d["test"] == "welch" and (d["n_seeds"], d["n_seeds_reference"]) == (3, 3)
    assert d["delta"] == pytest.approx(a.mean() - b.mean())
    assert d["p_value"] == pytest.approx(ref.pvalue) and d["welch_df"] == pytest.approx(ref.df)
    assert (d["delta_ci_low"], d["delta_ci_high"]) == pytest.approx((ci.low, ci.high))
    assert ref.pvalue >= 0.05 and not d["significant"]
    # Episode by episode within seeds the same difference looks significant: that is the
    # variance the seed-level test does not ignore. The pairs are kept beside it.
    only_default = sum(max(DEFAULT[s] - TEACHER[s], 0) for s in DEFAULT)
    only_run = sum(max(TEACHER[s] - DEFAULT[s], 0) for s in DEFAULT)
    assert (d["n_pairs"], d["only_run"], d["only_default"]) == (3 * N, only_run, only_default)
    p_pairs = binomtest(only_run, only_run + only_default).pvalue
    assert d["pair_p_value"] == pytest.approx(p_pairs) and p_pairs < 0.05
    assert d["pair_seeds"] == "0v0, 1v1, 2v2"
    blind = delta(table.blind_deltas, "default")
    ref_blind = ttest_ind(rates(DEFAULT), rates(BLIND), equal_var=False)
    assert blind["p_value"] == pytest.approx(ref_blind.pvalue) and blind["significant"]
    written = write_table(table, tmp_path / "out")
    md = written.markdown.read_text()
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    row = next(line for line in main.splitlines() if line.startswith("| teacher | teacher_none"))
    assert f"{100 * (a.mean() - b.mean()):+.1f} [" in row and f"p={ref.pvalue:.3g} p_adj=" in row
    assert " s=3v3 " in row
    assert "*" not in row.split("|")[5]  # Δ In-domain avg: no star from the episode pairs
    pairs = md.split("## Episode-level paired comparisons within training seeds")[1]
    assert f"p={p_pairs:.3g} n=60 (0v0, 1v1, 2v2)" in pairs
    csv = pd.read_csv(written.csv).set_index(["name", "group", "column"])
    line = csv.loc[("teacher_none", "in_domain", "average")]
    assert line["test"] == "welch" and line["n_seeds"] == 3 and line["seeds"] == "0, 1, 2"
    assert line["welch_p_value"] == pytest.approx(ref.pvalue)
    assert line["pair_p_value"] == pytest.approx(p_pairs)
    seeds = pd.read_csv(written.seeds_csv)
    per_seed = seeds[(seeds["name"] == "teacher_none") & (seeds["column"] == "average")]
    assert sorted(per_seed["seed"]) == [0, 1, 2] and set(per_seed["code_version"]) == {"commit-a"}
    assert per_seed["rate"].mean() == pytest.approx(line["rate"])


def test_a_row_with_one_run_is_compared_with_the_seeds_of_the_other(seeded, tmp_path):
    """The oracle (one run) against the default's three seeds: its Δ is its cell minus the
    default's cell, tested as one more draw of the default's seed distribution (t with 2 df at
    the seeds' SD times sqrt(1 + 1/3)); the episode pairs with the default's seed 0 stay beside
    it."""
    table = build_table(seeded)
    d = delta(table.deltas, "oracle")
    r = rates(DEFAULT)
    expected = 1.0 - r.mean()
    se = r.std(ddof=1) * np.sqrt(1 + 1 / 3)
    assert d["test"] == "seeds" and (d["n_seeds"], d["n_seeds_reference"]) == (1, 3)
    assert d["delta"] == pytest.approx(expected)
    cells = cell(table, "oracle")["rate"] - cell(table, "default")["rate"]
    assert d["delta"] == pytest.approx(cells)  # the difference of the two cells printed
    assert d["p_value"] == pytest.approx(2 * t_dist.sf(expected / se, 2))
    half = t_dist.ppf(0.975, 2) * se
    assert (d["delta_ci_low"], d["delta_ci_high"]) == pytest.approx(
        (expected - half, min(expected + half, 1.0)))  # fmt: skip
    only_run, both = N - DEFAULT[0], DEFAULT[0]
    assert d["pair_seeds"] == "-v0"
    assert (d["n_pairs"], d["both"], d["only_run"], d["only_default"]) == (N, both, only_run, 0)
    assert d["pair_p_value"] == pytest.approx(binomtest(only_run, only_run).pvalue)
    assert "seed variance is not estimated for oracle" in table.notes[0]
    main = write_table(table, tmp_path / "out").markdown.read_text().split("## Matched")[0]
    row = next(line for line in main.splitlines() if line.startswith("| reference | oracle"))
    assert f"{100 * expected:+.1f}" in row and " s=1v3 |" in row and " ckpt" not in row


def test_one_seed_per_row_says_seed_variance_is_not_estimated(tmp_path):
    store = Store(tmp_path / "results")
    fill_seeds(store, {"default": ("default", in_domain({0: (12, N)})),
                       "blind": ("reference", in_domain({0: (3, N)}))})  # fmt: skip
    table = build_table(store)
    assert not table.has_seeds
    assert table.notes[0].startswith("one training seed per row: seed variance is not estimated")
    assert "comparison of checkpoints" in table.notes[0]
    d = delta(table.blind_deltas, "default")
    assert d["test"] == "mcnemar" and d["p_value"] == pytest.approx(binomtest(9, 9).pvalue)
    power = next(n for n in table.section_notes["perturbed"] if "In-domain avg:" in n)
    assert "between checkpoints" in power and "seed variance not estimated" in power
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert "> note: one training seed per row: seed variance is not estimated" in md
    main = md.split("## Success under perturbation")[1]
    assert " ckpt" not in main and " s=" not in main and "## Episode-level paired" not in md


def test_reruns_of_a_row_and_seed_are_superseded_with_a_note(tmp_path):
    store = Store(tmp_path / "results")
    old = fill_seeds(store, {"default": ("default", in_domain({0: (2, N), 1: (10, N)}))})
    new = fill_seeds(store, {"default": ("default", in_domain({0: (12, N)}))},
                     code_version="commit-b", extra_config={"retrained": True})  # fmt: skip
    table = build_table(store)
    assert set(table.runs["run_id"]) == {new[("default", 0)], old[("default", 1)]}
    assert list(table.superseded["run_id"]) == [old[("default", 0)]]
    note = next(n for n in table.notes if "superseded" in n)
    assert old[("default", 0)] in note and new[("default", 0)] in note
    assert "seed 0" in note and "commit-a" in note and "commit-b" in note
    assert cell(table, "default")["rate"] == pytest.approx((12 / N + 10 / N) / 2)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert f"> note: {note}" in md


def test_power_is_welchs_at_each_rows_own_sds(seeded):
    """The detectable difference of each row is Welch's at its own and the default's SD
    (bench.report.inference, held against a simulation in test_report_inference), and the note
    states their median and range."""
    from bench.report.inference import welch_detectable_difference

    table = build_table(seeded)
    note = next(n for n in table.section_notes["perturbed"] if "In-domain avg:" in n)
    base = rates(DEFAULT)
    expected = {name: welch_detectable_difference(rates(k).std(ddof=1), 3, base.std(ddof=1), 3)
                for name, k in (("teacher_none", TEACHER), ("blind", BLIND))}  # fmt: skip
    for name, d in expected.items():
        assert delta(table.deltas, name)["detectable"] == pytest.approx(d)
    assert "Welch's test detects with 80 % power" in note
    assert f"±{100 * float(np.median(list(expected.values()))):.1f} pp median over 2 row(s)" in note
    low, high = sorted(expected, key=expected.get)
    assert f"±{100 * expected[low]:.1f} pp for {low} to ±{100 * expected[high]:.1f} pp for {high}" \
        in note  # fmt: skip
    assert f"{N} valid episodes per seed" in note
    oracle = delta(table.deltas, "oracle")  # one run against three seeds: noncentral t, 2 df
    from scipy.optimize import brentq
    from scipy.stats import nct

    crit = t_dist.ppf(0.975, 2)
    nc = brentq(lambda x: nct.sf(crit, 2, x) + np.nan_to_num(nct.cdf(-crit, 2, x)) - 0.8, 0.1, 30)
    assert oracle["detectable"] == pytest.approx(nc * base.std(ddof=1) * np.sqrt(1 + 1 / 3))


def test_chunked_scans_pair_the_same_seeds(seeded, monkeypatch):
    import bench.report.table as report

    whole = build_table(seeded)
    monkeypatch.setattr(report, "MASK_BITS", 8)  # 6 reference runs lead, 2 others per scan
    chunked = build_table(seeded)
    key = ["name", "group", "column"]
    for frame in ("cells", "deltas", "blind_deltas"):
        pd.testing.assert_frame_equal(
            getattr(whole, frame).sort_values(key).reset_index(drop=True),
            getattr(chunked, frame).sort_values(key).reset_index(drop=True),
        )


def seeded_with_categories() -> dict:
    rows = {}
    for name, axis, ks in (("default", "default", DEFAULT), ("teacher_none", "teacher", TEACHER),
                           ("blind", "reference", BLIND)):  # fmt: skip
        rows[name] = (axis, {s: {("A", "in_domain", 0, "perturbed"): rate_string(k, N),
                                 ("A", "camera", 1, "perturbed"): rate_string(k // 2, 10),
                                 ("A", "camera", 1, "clean"): rate_string(k // 2 + 1, 10)}
                             for s, k in ks.items()})  # fmt: skip
    return rows


def test_figures_show_every_seed_and_name_the_suite(tmp_path, monkeypatch):
    suite = tmp_path / "my_suite_file.yaml"
    suite.write_text("name: quick_push\ntasks: {}\n")
    store = Store(tmp_path / "results")
    fill_seeds(store, seeded_with_categories(), suite="a931d8ea66236fe1", suite_path=suite)
    figures = {}
    original = plots.save_figure

    def keep(fig, path, max_width_px=None):
        points = [line for ax in fig.axes for line in ax.get_lines()
                  if line.get_markersize() < 3.5 and line.get_linestyle() == "None"]  # fmt: skip
        figures[path.name] = (fig._suptitle.get_text(), sum(len(p.get_xdata()) for p in points))
        return original(fig, path, max_width_px)

    monkeypatch.setattr(plots, "save_figure", keep)
    table = build_table(store)
    assert table.suite_label == "quick_push (a931d8ea66236fe1)"
    written = write_table(table, tmp_path / "out")
    assert written.markdown.read_text().startswith("# Ablation table (quick_push (a931d8ea6")
    for name, (title, _) in figures.items():
        assert "quick_push (a931d8ea66236fe1)" in title, name
    # Three rows of 3 seeds in 3 panels (In-domain avg, camera, Total); the forest has two rows
    # of 3 seeds against the default in 2 panels; levels: 3 rows of 3 seeds at one level.
    assert figures["ablation_categories.png"][1] == 3 * 3 * 3
    assert figures["ablation_forest.png"][1] == 2 * 3 * 2
    assert figures["ablation_levels.png"][1] == 3 * 3
    for path in written.plots:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    suite.unlink()  # the file moved: the name falls back to its stem
    assert build_table(store).suite_label == "my_suite_file (a931d8ea66236fe1)"


def test_benchmark_times_rows_of_several_seeds(capsys):
    from bench.cli import main

    assert main(["benchmark", "table", "--rows", "600", "--runs", "3", "--seeds", "2"]) == 0
    printed = capsys.readouterr().out
    assert "600 synthetic episodes over 6 runs (3 rows x 2 seeds)" in printed


def test_against_compares_every_row_with_the_row_asked_for(tmp_path):
    """`--against conv_bc`: an augmented twin (conv_bc_color) against its plain row, at the seed
    level, with the same test as against the default; an unknown row is refused."""
    plain, jittered = {0: 10, 1: 12, 2: 11}, {0: 15, 1: 17, 2: 18}
    store = Store(tmp_path / "results")
    fill_seeds(store, {
        **seeded_rows(),
        "conv_bc": ("reference", in_domain({s: (k, N) for s, k in plain.items()})),
        "conv_bc_color": ("augmentation", in_domain({s: (k, N) for s, k in jittered.items()})),
    })  # fmt: skip
    table = build_table(store, against="conv_bc")
    assert table.default_name == "conv_bc"
    d = delta(table.deltas, "conv_bc_color")
    ref = ttest_ind(rates(jittered), rates(plain), equal_var=False)
    assert d["test"] == "welch"
    assert d["delta"] == pytest.approx(rates(jittered).mean() - rates(plain).mean())
    assert d["p_value"] == pytest.approx(ref.pvalue) and d["significant"] == (ref.pvalue < 0.05)
    assert "conv_bc" not in set(table.deltas["name"])  # no row against itself
    assert delta(table.deltas, "default")["delta"] == pytest.approx(
        rates(DEFAULT).mean() - rates(plain).mean())  # fmt: skip
    assert any("--against conv_bc" in n for n in table.notes)
    md = write_table(table, tmp_path / "out").markdown.read_text()
    assert "Δ: difference vs the `conv_bc` row (`--against`)" in md
    assert "detectable" in md and "vs 'conv_bc' that Welch's test detects" in md
    with pytest.raises(UserError, match="--against 'conv_bc_colour': no such row"):
        build_table(store, against="conv_bc_colour")
    store.close()


def test_a_policy_of_eval_beside_the_published_default_is_compared_with_its_pooled_seeds(
    tmp_path,
):
    """Issue: "your row's Δ is not the difference of the cells beside it". One checkpoint's run
    (axis adhoc, as `eval --policy` stores it; its episodes are conv BC seed 0's) added to a copy
    of results/embedded-default: its Δ Total is its cell minus the default's six-seed cell, and
    the cell says it compares one run with six seeds."""
    import shutil
    from pathlib import Path

    from bench.store import EpisodeRecord

    folder = Path(__file__).resolve().parents[1] / "results" / "embedded-default"
    results = tmp_path / "copy"
    results.mkdir()
    shutil.copy(folder / "store.sqlite", results / "store.sqlite")
    store = Store(results)
    runs = store.runs_df()
    source = runs[(runs["name"] == "conv_bc") & runs["config_json"].str.contains('"seed":0,')]
    episodes = store.episodes_df([source["run_id"].iloc[0]])
    suite = source["suite_path"].iloc[0], source["suite_hash"].iloc[0]
    run = store.ensure_run("my_policy", {"axis": "adhoc", "seed": 0}, "my_policy.ckpt", *suite,
                           "mine")  # fmt: skip
    store.record_episodes(run, [
        EpisodeRecord(e.variant_id, e.arm, e.task, e.category, e.level, e.seed,
                      None if pd.isna(e.success) else bool(e.success), e.steps, e.wall_s, e.error)
        for e in episodes.itertuples()
    ])  # fmt: skip
    store.set_status(run, "done")
    table = build_table(store)
    d = delta(table.deltas, "my_policy", "perturbed", "total")
    mine, default = cell(table, "my_policy", "perturbed", "total"), cell(table, "default",
                                                                          "perturbed", "total")
    assert default["n_seeds"] == 6 and mine["n_seeds"] == 1
    assert d["test"] == "seeds" and d["delta"] == pytest.approx(mine["rate"] - default["rate"])
    md = write_table(table, tmp_path / "out").markdown.read_text()
    lines = md.split("## Success under perturbation")[1].splitlines()
    header = next(line for line in lines if line.startswith("| Axis |")).split(" | ")
    def shown(name: str) -> list[str]:
        return next(line for line in lines if f"| {name} |" in line).split(" | ")

    total, delta_total = (shown("my_policy")[header.index(c)] for c in ("Total", "Δ Total"))
    assert total.startswith(f"{100 * mine['rate']:.1f} [")
    assert shown("default")[header.index("Total")].startswith(f"{100 * default['rate']:.1f} [")
    expected = f"{100 * mine['rate'] - 100 * default['rate']:+.1f}"
    assert delta_total.startswith(expected) and delta_total.endswith(" s=1v6")  # the cells' Δ
    store.close()


def test_rows_of_other_seeds_than_the_default_are_flagged(tmp_path):
    """A row of seeds 0-2 against a default of 0-5 (`other seeds`) and a row with seeds the
    default lacks are marked ‡ and named with their seeds under the table; a row of the default's
    own seeds is not."""
    store = Store(tmp_path / "results")
    six = {s: (10 + s % 3, N) for s in range(6)}
    fill_seeds(store, {
        "default": ("default", in_domain(six)),
        "same": ("x", in_domain({s: (12, N) if s % 2 else (14, N) for s in range(6)})),
        "half": ("x", in_domain({0: (15, N), 1: (16, N), 2: (14, N)})),
        "later": ("x", in_domain({6: (15, N), 7: (13, N)})),
    })  # fmt: skip
    table = build_table(store)
    flags = {name: delta(table.deltas, name)["seed_flag"] for name in ("same", "half", "later")}
    assert flags == {"same": "", "half": "other seeds", "later": "seeds the reference lacks"}
    md = write_table(table, tmp_path / "out").markdown.read_text()
    main = md.split("## Success under perturbation")[1].split("## Matched clean")[0]
    rows = {line.split(" | ")[1]: line for line in main.splitlines() if line.startswith("| x |")}
    assert " s=3v6‡ |" in rows["half"] and " s=2v6‡ |" in rows["later"]
    assert "‡" not in rows["same"]
    note = next(n for n in table.section_notes["perturbed"] if n.startswith("‡"))
    assert "the default (0–5)" in note and "half (0–2)" in note
    assert "later (6, 7, seeds the reference lacks)" in note and "same" not in note
