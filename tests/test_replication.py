"""The table of one seed set (`table --seeds`) and the replication check (`--replicate`): two
disjoint seed sets of one grid, every Δ compared. Expected verdicts come from per-seed rates
chosen so that scipy's Welch test stars (or does not star) each Δ."""

from __future__ import annotations

import subprocess
import sys

import pytest
from scipy.stats import ttest_ind
from synthetic_store import fill_seeds, in_domain

from bench.core.errors import UserError
from bench.report.output import make_replication, make_table
from bench.report.table import build_table
from bench.store import Store

N = 20  # in-domain episodes per seed


def store_with(tmp_path, rows: dict[str, dict[int, int]]) -> Store:
    """rows: name -> {seed: successes of N}; the oracle is added without a seed."""
    store = Store(tmp_path / "results")
    spec = {name: ("reference" if name == "blind" else "default" if name == "default" else "x",
                   in_domain({s: (k, N) for s, k in seeds.items()}))
            for name, seeds in rows.items()}  # fmt: skip
    spec["oracle"] = ("reference", in_domain({None: (N, N)}))
    fill_seeds(store, spec)
    return store


def welch_p(a: list[int], b: list[int]) -> float:
    return float(ttest_ind([k / N for k in a], [k / N for k in b], equal_var=False).pvalue)


AGREE = {  # `better` is above the default in both seed sets, starred in the first only
    "default": {0: 10, 1: 11, 2: 12, 3: 10, 4: 8, 5: 12},
    "better": {0: 17, 1: 18, 2: 18, 3: 16, 4: 10, 5: 19},
    "blind": {0: 2, 1: 3, 2: 1, 3: 2, 4: 2, 5: 3},
}
FLIP = {  # `flip` is starred above the default on seeds 0-2 and starred below it on 3-5
    "default": {0: 10, 1: 11, 2: 12, 3: 10, 4: 11, 5: 12},
    "flip": {0: 17, 1: 18, 2: 18, 3: 3, 4: 4, 5: 2},
    "blind": {0: 2, 1: 3, 2: 1, 3: 2, 4: 2, 5: 3},
}


def seeds_of(rows, seeds):
    return [rows[s] for s in seeds]


def test_seeds_option_tabulates_one_seed_set_and_keeps_the_untrained_rows(tmp_path):
    table = build_table(store_with(tmp_path, AGREE), seeds=(3, 4, 5))
    assert dict(zip(table.rows["name"], table.rows["seeds"], strict=True)) == {
        "default": "3, 4, 5", "better": "3, 4, 5", "blind": "3, 4, 5", "oracle": "-"
    }  # fmt: skip
    assert any("training seeds 3, 4, 5 only (--seeds): 9 run(s)" in n for n in table.notes)
    with pytest.raises(UserError, match="--seeds 7, 8: no run of these training seeds"):
        build_table(store_with(tmp_path / "b", AGREE), seeds=(7, 8))


def test_replication_holds_when_a_star_of_one_set_keeps_its_sign(tmp_path):
    d, b = AGREE["default"], AGREE["better"]
    assert welch_p(seeds_of(b, (0, 1, 2)), seeds_of(d, (0, 1, 2))) < 0.05
    assert welch_p(seeds_of(b, (3, 4, 5)), seeds_of(d, (3, 4, 5))) >= 0.05
    report = make_replication(_results(tmp_path, AGREE), (0, 1, 2), (3, 4, 5))
    rep, written = report.replication, report.written
    cell = rep.cells.set_index(["reference", "name", "group", "column"])
    better = cell.loc[("default", "better", "in_domain", "average")]
    assert better["verdict"] == "starred in A" and better["delta_b"] > 0
    assert rep.holds and "holds" in rep.summary()
    out = written[0].parent
    assert (out / "seeds_0_1_2" / "ablation_table.md").is_file()
    assert (out / "seeds_3_4_5" / "ablation_table.md").is_file()
    assert "| default | better | in-domain | average |" in written[0].read_text()


def test_the_headline_pools_both_seed_sets_and_each_row_meets_itself(tmp_path):
    """OUT holds the table of seeds 0-5 pooled (what `table` alone writes for this store), the
    sets are its check, and the page tests each row's seeds 3-5 against its seeds 0-2."""
    results = _results(tmp_path, AGREE)
    report = make_replication(results, (0, 1, 2), (3, 4, 5), tmp_path / "out")
    rows = report.pooled.table.rows
    runs = dict(zip(rows["name"], rows["n_runs"], strict=True))
    assert runs == {"default": 6, "better": 6, "blind": 6, "oracle": 1}
    make_table(results, tmp_path / "alone")
    for name in ("ablation_table.md", "ablation_table.csv"):
        assert (tmp_path / "out" / name).read_text() == (tmp_path / "alone" / name).read_text()
    self_tests = report.replication.self_tests.set_index(["name", "column"])
    d = AGREE["default"]
    got = self_tests.loc[("default", "average")]
    a, b = seeds_of(d, (0, 1, 2)), seeds_of(d, (3, 4, 5))
    assert got["delta"] == pytest.approx((sum(b) - sum(a)) / 3 / N)
    assert got["p_value"] == pytest.approx(welch_p(b, a))
    md = (tmp_path / "out" / "ablation_replication.md").read_text()
    assert "## Each row against itself" in md and "| default | In-domain avg |" in md


def test_replication_fails_on_opposite_stars_and_the_command_exits_1(tmp_path):
    d, f = FLIP["default"], FLIP["flip"]
    assert welch_p(seeds_of(f, (0, 1, 2)), seeds_of(d, (0, 1, 2))) < 0.05
    assert welch_p(seeds_of(f, (3, 4, 5)), seeds_of(d, (3, 4, 5))) < 0.05
    results = _results(tmp_path, FLIP)
    rep = make_replication(results, (0, 1, 2), (3, 4, 5)).replication
    verdicts = rep.failures.set_index(["reference", "name", "column"])["verdict"]
    assert verdicts[("default", "flip", "average")] == "opposite stars"
    assert not rep.holds
    cli = [sys.executable, "-m", "bench.cli", "table", "--results", str(results)]
    proc = subprocess.run([*cli, "--seeds", "0,1,2", "--replicate", "3,4,5"],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert "opposite stars: flip vs default, in_domain average" in proc.stdout
    shared = subprocess.run([*cli, "--seeds", "0,1,2", "--replicate", "2,3"],
                            capture_output=True, text=True)  # fmt: skip
    assert shared.returncode == 2 and "disjoint from --seeds (both have 2)" in shared.stderr


def _results(tmp_path, rows):
    store_with(tmp_path, rows)
    return tmp_path / "results"


def test_the_readme_findings_are_written_from_the_store(tmp_path):
    """Between its markers a folder's README gets the pooled Δ and the split from `table
    --seeds A --replicate B`; the hand-written rest stays; one marker alone is refused."""
    from bench.report.findings import BEGIN, END

    results = _results(tmp_path, AGREE)
    readme = results / "README.md"
    readme.write_text(f"# hand-written\n\n{BEGIN}\nstale: +99.9\n{END}\n\n## Sittings\n")
    report = make_replication(results, (0, 1, 2), (3, 4, 5))
    text = readme.read_text()
    assert readme in report.written and "stale" not in text
    assert text.startswith("# hand-written\n\n" + BEGIN)
    assert text.endswith(END + "\n\n## Sittings\n")
    d = report.pooled.table.deltas
    better = d[(d["name"] == "better") & (d["column"] == "average")].iloc[0]
    star = "*" if better["significant_adjusted"] else ""
    assert f"| better | 0–5 | {100 * better['delta']:+.1f}{star} [" in text
    assert f"p={better['p_value']:.2g} p_adj={better['p_adjusted']:.2g}" in text
    assert "default against itself, in-domain" in text and report.replication.summary() in text
    readme.write_text(f"# only one\n\n{BEGIN}\n")
    with pytest.raises(UserError, match="findings markers in order"):
        make_replication(results, (0, 1, 2), (3, 4, 5))
    readme.write_text("# no markers\n")
    make_replication(results, (0, 1, 2), (3, 4, 5))
    assert readme.read_text() == "# no markers\n"
