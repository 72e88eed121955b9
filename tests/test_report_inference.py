"""The inference behind the table's marks (bench.report.inference): Holm and Benjamini–Hochberg
against hand-worked adjustments, the power of Welch's test against a simulation of scipy's
Welch test, and the one-run-against-seeds test against its definition and a simulation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from bench.core.stats import detectable_two_sample_difference
from bench.report.inference import (
    benjamini_hochberg,
    holm,
    one_vs_seeds,
    one_vs_seeds_detectable,
    welch_detectable_difference,
    welch_power,
)

DRAWS = 4000  # simulated experiments per check: the power's binomial SE is at most 0.008
TOLERANCE = 0.025  # about three SEs of a simulated power near 0.8 (sqrt(0.16 / 4000) = 0.0063)


def test_holm_and_benjamini_hochberg_match_hand_worked_adjustments():
    p = [0.01, 0.04, 0.03, 0.005, float("nan")]
    # Holm: sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04, then
    # monotone (0.06 carries to the last): 0.02, 0.03, 0.06, 0.06.
    assert holm(p)[:4] == pytest.approx([0.03, 0.06, 0.06, 0.02])
    # BH: sorted times 4/1, 4/2, 4/3, 4/4 = 0.02, 0.02, 0.04, 0.04 (already monotone).
    assert benjamini_hochberg(p)[:4] == pytest.approx([0.02, 0.04, 0.04, 0.02])
    assert np.isnan(holm(p)[4]) and np.isnan(benjamini_hochberg(p)[4])  # untested stays NaN
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert np.isnan(holm([float("nan")])).all() and benjamini_hochberg([]).size == 0


def _simulated_welch_power(delta, sd1, k1, sd2, k2, rng) -> float:
    a = rng.normal(delta, sd1, (DRAWS, k1))
    b = rng.normal(0.0, sd2, (DRAWS, k2))
    return float((sps.ttest_ind(a, b, axis=1, equal_var=False).pvalue < 0.05).mean())


@pytest.mark.parametrize("sd1, sd2", [(0.05, 0.05), (0.03, 0.08)])
def test_welch_detectable_difference_holds_against_a_simulation_at_3_v_3_seeds(sd1, sd2):
    """At the difference the code says Welch's test detects with 80 % power, scipy's Welch test
    on simulated 3 v 3 seeds rejects in 80 % of the draws (within TOLERANCE)."""
    rng = np.random.default_rng(47)
    d = welch_detectable_difference(sd1, 3, sd2, 3)
    assert welch_power(d, sd1, 3, sd2, 3) == pytest.approx(0.8, abs=1e-6)
    assert _simulated_welch_power(d, sd1, 3, sd2, 3, rng) == pytest.approx(0.8, abs=TOLERANCE)


def test_students_pooled_sd_figure_overstates_welchs_power_at_3_v_3():
    """The old note's figure (Student's t, 2k - 2 df) is smaller than what Welch needs: at it,
    the simulated Welch test has well under 80 % power; Welch needs about 14 % more."""
    rng = np.random.default_rng(52)
    sd = 0.05
    student = float(detectable_two_sample_difference(sd, 3))
    welch = welch_detectable_difference(sd, 3, sd, 3)
    assert welch / student == pytest.approx(3.51 / 3.07, abs=0.01)
    assert _simulated_welch_power(student, sd, 3, sd, 3, rng) < 0.8 - TOLERANCE


def test_welch_power_edge_cases():
    assert np.isnan(welch_detectable_difference(0.0, 3, 0.0, 3))  # no variance to test against
    assert np.isnan(welch_detectable_difference(0.05, 1, 0.05, 3))  # one seed: no Welch test
    assert np.isnan(welch_detectable_difference(float("nan"), 3, 0.05, 3))
    one_sided = welch_detectable_difference(0.05, 3, 0.0, 3)  # one side's seeds tie
    nc = one_vs_seeds_detectable(1.0, 3) / np.sqrt(1 + 1 / 3)  # Student's one-sample, 2 df
    assert one_sided == pytest.approx(nc * 0.05 / np.sqrt(3), rel=1e-3)
    assert welch_detectable_difference(0.05, 6, 0.05, 6) < welch_detectable_difference(
        0.05, 3, 0.05, 3)  # fmt: skip


def test_one_run_against_seeds_is_the_prediction_interval_t_test():
    seeds = np.array([0.40, 0.45, 0.50, 0.42, 0.48, 0.47])
    m, s, k = seeds.mean(), seeds.std(ddof=1), len(seeds)
    delta, low, high, p = one_vs_seeds(0.70, m, s, k)
    se = s * np.sqrt(1 + 1 / k)
    assert delta == pytest.approx(0.70 - m)
    assert p == pytest.approx(2 * sps.t.sf((0.70 - m) / se, k - 1))
    half = sps.t.ppf(0.975, k - 1) * se
    assert (low, high) == pytest.approx((delta - half, delta + half))
    assert np.isnan(one_vs_seeds(0.7, 0.5, 0.1, 1)[3])  # one seed on the other side: no test
    tied = one_vs_seeds(0.7, 0.5, 0.0, 3)
    assert tied[0] == pytest.approx(0.2) and tied[1] == tied[2] and np.isnan(tied[3])


def test_one_run_against_seeds_holds_its_level_and_power_in_simulation():
    """A run drawn from the seeds' own distribution is flagged in 5 % of the draws; one shifted
    by the stated detectable difference in 80 %."""
    rng = np.random.default_rng(7)
    sd, k = 0.05, 6
    seeds = rng.normal(0.5, sd, (DRAWS, k))
    same = rng.normal(0.5, sd, DRAWS)
    m, s = seeds.mean(axis=1), seeds.std(axis=1, ddof=1)
    assert (one_vs_seeds(same, m, s, k)[3] < 0.05).mean() == pytest.approx(0.05, abs=0.012)
    d = one_vs_seeds_detectable(sd, k)
    shifted = (one_vs_seeds(same + d, m, s, k)[3] < 0.05).mean()
    assert shifted == pytest.approx(0.8, abs=TOLERANCE)
