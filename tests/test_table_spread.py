"""The table's seed-spread section: per-seed rates, their SD, the part of it the episodes explain
(binomial noise) and Brown–Forsythe's test of two rows' spreads. Expected values are computed here
from the outcome strings, numpy and scipy, never from the code under test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import levene
from synthetic_store import fill_seeds, in_domain

from bench.report.output import write_table
from bench.report.spread import episode_noise_sd, excess_sd, spread_frame, spread_p_value
from bench.report.table import build_table
from bench.store import Store

N = 50  # in-domain episodes per seed
DEFAULT = {0: 30, 1: 29, 2: 43, 3: 48, 4: 38}  # the spread of the ARPS default at quick
STEADY = {0: 40, 1: 41, 2: 39, 3: 40, 4: 42}  # seeds that agree up to episode noise
BLIND = {0: 7, 1: 8}


def store_with_rows(tmp_path) -> Store:
    store = Store(tmp_path / "results")
    fill_seeds(store, {
        "default": ("default", in_domain({s: (k, N) for s, k in DEFAULT.items()})),
        "steady": ("recipe", in_domain({s: (k, N) for s, k in STEADY.items()})),
        "blind": ("reference", in_domain({s: (k, N) for s, k in BLIND.items()})),
        "oracle": ("reference", in_domain({None: (N, N)})),
    })  # fmt: skip
    return store


def line(frame, name):
    return frame[(frame["Run"] == name) & (frame["Column"] == "In-domain avg")].iloc[0]


def test_spread_splits_the_seed_sd_into_episode_noise_and_the_rest(tmp_path):
    frame = spread_frame(build_table(store_with_rows(tmp_path)))
    for name, counts in (("default", DEFAULT), ("steady", STEADY)):
        p = np.array(list(counts.values())) / N
        sd = np.std(p, ddof=1)
        noise = np.sqrt(np.mean(p * (1 - p) / (N - 1)))
        got = line(frame, name)
        assert got["Seeds"] == 5
        assert got["Per-seed %"] == ", ".join(f"{s}: {100 * k / N:.0f}" for s, k in counts.items())
        assert got["SD (pp)"] == round(100 * sd, 1)
        assert got["Episode noise (pp)"] == round(100 * noise, 1)
        assert got["Beyond episodes (pp)"] == round(100 * np.sqrt(max(0.0, sd**2 - noise**2)), 1)
    # The steady row's seeds differ by less than its episodes explain: nothing is left beyond them.
    assert line(frame, "steady")["Beyond episodes (pp)"] == 0.0
    assert line(frame, "default")["Beyond episodes (pp)"] > 10


def test_spread_test_is_brown_forsythe_against_the_default(tmp_path):
    frame = spread_frame(build_table(store_with_rows(tmp_path)))
    expected = levene(np.array(list(STEADY.values())) / N, np.array(list(DEFAULT.values())) / N,
                      center="median").pvalue  # fmt: skip
    assert line(frame, "steady")["Spread vs default p"] == f"{expected:.3g}"
    assert line(frame, "default")["Spread vs default p"] == "—"
    # Two seeds cannot test a spread (both deviations from the median are equal): no p.
    assert line(frame, "blind")["Spread vs default p"] == "—"
    assert "oracle" not in set(frame["Run"])  # one run: no spread to show
    # The section is one family: Holm's adjustment over its tests stands beside the raw p, by
    # hand from the section's own raw p (printed to 3 significant figures, so approx).
    tested = frame[frame["Spread vs default p"] != "—"]
    raw = sorted(float(v) for v in tested["Spread vs default p"])
    steps = np.maximum.accumulate([v * (len(raw) - i) for i, v in enumerate(raw)])
    mine = float(line(frame, "steady")["Spread vs default p"])
    expected_adj = min(1.0, steps[raw.index(mine)])
    assert float(line(frame, "steady")["Spread vs default p_adj"]) == pytest.approx(
        expected_adj, rel=5e-3)  # fmt: skip
    assert line(frame, "default")["Spread vs default p_adj"] == "—"


def test_spread_section_is_written_under_the_paired_comparisons(tmp_path):
    written = write_table(build_table(store_with_rows(tmp_path)), tmp_path / "out")
    md = written.markdown.read_text()
    assert md.index("## Seed spread") > md.index("## Episode-level paired comparisons")
    assert "| default | default | In-domain avg | 5 |" in md


def test_spread_helpers_on_edge_cases():
    assert np.isnan(episode_noise_sd(np.array([0.5]), np.array([1])))
    assert excess_sd(0.03, 0.05) == 0.0
    assert np.isclose(excess_sd(0.05, 0.03), 0.04)
    assert np.isnan(spread_p_value(np.array([0.2, 0.8]), np.array([0.4, 0.5, 0.6])))
    assert np.isnan(spread_p_value(np.array([0.5, 0.5, 0.5]), np.array([0.4, 0.4, 0.4])))
