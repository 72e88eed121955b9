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
from bench.report.output import make_replication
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
    _, _, rep, written = make_replication(_results(tmp_path, AGREE), (0, 1, 2), (3, 4, 5))
    cell = rep.cells.set_index(["reference", "name", "group", "column"])
    better = cell.loc[("default", "better", "in_domain", "average")]
    assert better["verdict"] == "starred in A" and better["delta_b"] > 0
    assert rep.holds and "holds" in rep.summary()
    assert (written[0].parent / "replication" / "ablation_table.md").is_file()
    assert "| default | better | in-domain | average |" in written[0].read_text()


def test_replication_fails_on_opposite_stars_and_the_command_exits_1(tmp_path):
    d, f = FLIP["default"], FLIP["flip"]
    assert welch_p(seeds_of(f, (0, 1, 2)), seeds_of(d, (0, 1, 2))) < 0.05
    assert welch_p(seeds_of(f, (3, 4, 5)), seeds_of(d, (3, 4, 5))) < 0.05
    results = _results(tmp_path, FLIP)
    _, _, rep, _ = make_replication(results, (0, 1, 2), (3, 4, 5))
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
