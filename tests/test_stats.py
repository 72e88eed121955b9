"""Statistics against scipy and published worked examples."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest, sem, ttest_ind
from scipy.stats import t as t_dist

from bench.core import stats


@pytest.mark.parametrize("k,n", [(0, 1), (0, 20), (3, 10), (7, 9), (20, 20), (412, 1000)])
def test_wilson_matches_scipy(k, n):
    lo, hi = stats.wilson_interval(k, n)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (float(lo), float(hi)) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_known_value_and_vectorised():
    # 81 successes of 263 (Newcombe 1998, single-proportion example): Wilson 95 % = 0.2553 .. 0.3662
    lo, hi = stats.wilson_interval(np.array([81, 0]), np.array([263, 0]))
    assert lo[0] == pytest.approx(0.2553, abs=1e-4) and hi[0] == pytest.approx(0.3662, abs=1e-4)
    assert np.isnan(lo[1]) and np.isnan(hi[1])
    assert np.isnan(stats.rate(0, 0)) and stats.rate(3, 4) == 0.75


@pytest.mark.parametrize("b,c", [(0, 6), (6, 16), (10, 10), (1, 0), (37, 21)])
def test_mcnemar_exact_matches_binomial_test(b, c):
    expected = binomtest(b, b + c, 0.5).pvalue
    assert float(stats.mcnemar_exact(b, c)) == pytest.approx(expected, rel=1e-12)


def test_mcnemar_known_values():
    assert float(stats.mcnemar_exact(0, 6)) == pytest.approx(2 * 0.5**6)  # 0.03125
    assert float(stats.mcnemar_exact(6, 16)) == pytest.approx(0.052478790283203125)
    assert float(stats.mcnemar_exact(0, 0)) == 1.0  # no discordant pair: no evidence


def test_paired_interval_matches_published_example():
    # Cavo et al. 2012 paired table (59, 6 / 16, 80); Fagerland, Lydersen & Laake, "Statistical
    # analysis of contingency tables", ch. 8: Newcombe square-and-add -0.0621 (-0.1186 to -0.0046).
    lo, hi = stats.paired_difference_interval(59, 6, 16, 161)
    assert (float(lo), float(hi)) == pytest.approx((-0.1186, -0.0046), abs=5e-5)
    cmp = stats.compare_paired(59, 6, 16, 161)
    assert cmp.delta == pytest.approx(-0.0621, abs=5e-5)
    assert cmp.p_value == pytest.approx(binomtest(6, 22).pvalue)
    assert not cmp.significant


def test_paired_interval_is_antisymmetric_and_contains_estimate():
    lo, hi = stats.paired_difference_interval(30, 12, 4, 60)
    lo_swapped, hi_swapped = stats.paired_difference_interval(30, 4, 12, 60)
    assert float(lo) == pytest.approx(-float(hi_swapped))
    assert float(hi) == pytest.approx(-float(lo_swapped))
    assert lo < (12 - 4) / 60 < hi
    empty = stats.paired_difference_interval(0, 0, 0, 0)
    assert np.isnan(empty[0]) and np.isnan(empty[1])


def test_detectable_difference_matches_a_hand_computed_value():
    # n = 100 pairs, psi = 0.2, alpha 0.05 two-sided (z_a = 1.959964), power 0.8 (z_b = 0.841621):
    # d = sqrt(0.2) * (1.959964 * 10 + 0.841621 * sqrt(100 + 0.708326 - 3.841459)) / 100.708326
    #   = 0.447214 * (19.59964 + 0.841621 * 9.842097) / 100.708326 = 0.447214 * 27.88322 / 100.70833
    #   = 0.12382
    d = float(stats.detectable_paired_difference(100, 0.2))
    assert d == pytest.approx(0.12382, abs=1e-5)
    # And it solves Connor's sample-size formula it was derived from.
    z_a, z_b = 1.959963984540054, 0.8416212335729143
    n = ((z_a * np.sqrt(0.2) + z_b * np.sqrt(0.2 - d**2)) / d) ** 2
    assert n == pytest.approx(100.0, rel=1e-9)


def test_detectable_difference_shrinks_with_n_and_grows_with_discordance():
    n = np.array([20, 50, 100, 400, 1600])
    d = stats.detectable_paired_difference(n, 0.5)
    assert np.all(np.diff(d) < 0)
    assert float(d[-1]) == pytest.approx(float(d[-2]) / 2, rel=0.02)  # ~ 1 / sqrt(n) for large n
    by_psi = stats.detectable_paired_difference(200, np.array([0.05, 0.2, 0.5]))
    assert np.all(np.diff(by_psi) > 0)
    strict = stats.detectable_paired_difference(100, 0.2, alpha=0.01, power=0.9)
    assert float(strict) > float(stats.detectable_paired_difference(100, 0.2))


def test_detectable_difference_edge_cases():
    # Ten pairs at psi = 0.5 would need d = 0.555 > psi: no difference reaches 80 % power.
    assert np.isinf(stats.detectable_paired_difference(10, 0.5))
    assert np.isinf(stats.detectable_paired_difference(2, 0.5))  # n < z_a^2 - z_b^2
    assert np.isnan(stats.detectable_paired_difference(0, 0.5))
    assert np.isnan(stats.detectable_paired_difference(100, 0.0))


# -- seed-level statistics -----------------------------------------------------------------------

PER_SEED = [
    (np.array([0.55, 0.62, 0.70]), np.array([0.10, 0.18, 0.12])),
    (np.array([0.2, 0.8, 0.5, 0.35]), np.array([0.4, 0.45])),
    (np.array([0.9, 0.9, 0.4]), np.array([0.4, 0.45, 0.35, 0.5, 0.3])),
]


@pytest.mark.parametrize("rates", [a for a, _ in PER_SEED] + [b for _, b in PER_SEED])
def test_t_interval_matches_scipy(rates):
    k = len(rates)
    lo, hi = stats.t_interval(rates.mean(), rates.std(ddof=1), k)
    expected = t_dist.interval(0.95, k - 1, loc=rates.mean(), scale=sem(rates))
    assert (float(lo), float(hi)) == pytest.approx(expected, rel=1e-12)


def test_t_interval_needs_two_replicates_and_is_vectorised():
    lo, hi = stats.t_interval(np.array([0.5, 0.5]), np.array([0.1, np.nan]), np.array([3, 1]))
    assert np.isfinite(lo[0]) and np.isnan(lo[1]) and np.isnan(hi[1])


@pytest.mark.parametrize("a,b", PER_SEED)
def test_welch_matches_scipy(a, b):
    w = stats.welch_test(a.mean(), a.std(ddof=1), len(a), b.mean(), b.std(ddof=1), len(b))
    ref = ttest_ind(a, b, equal_var=False)
    ci = ref.confidence_interval(0.95)
    assert float(w.delta) == pytest.approx(a.mean() - b.mean(), rel=1e-12)
    assert float(w.p_value) == pytest.approx(ref.pvalue, rel=1e-9)
    assert float(w.df) == pytest.approx(ref.df, rel=1e-12)
    assert (float(w.ci_low), float(w.ci_high)) == pytest.approx((ci.low, ci.high), rel=1e-9)


def test_welch_edge_cases():
    one = stats.welch_test(0.5, np.nan, 1, 0.4, 0.1, 3)  # one replicate: no variance to test
    assert np.isnan(one.delta) and np.isnan(one.p_value) and np.isnan(one.ci_low)
    agree = stats.welch_test(0.5, 0.0, 3, 0.4, 0.0, 3)  # seeds that agree exactly: no p
    assert float(agree.delta) == pytest.approx(0.1) and np.isnan(agree.p_value)
    assert float(agree.ci_low) == float(agree.ci_high) == pytest.approx(0.1)


def test_detectable_two_sample_difference_textbook_and_simulated_power():
    # Cohen (1988): 64 per group detect d = 0.5 SD at alpha 0.05 two-sided, power 0.8.
    assert float(stats.detectable_two_sample_difference(1.0, 64)) == pytest.approx(0.5, abs=0.002)
    d3 = float(stats.detectable_two_sample_difference(0.1, 3))
    # The difference it states has the stated power: simulate two-sample t-tests with 3 normal
    # replicates per side at that difference (SD 0.1).
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.1, (20000, 3))
    y = rng.normal(d3, 0.1, (20000, 3))
    power = float((ttest_ind(x, y, axis=1).pvalue < 0.05).mean())
    assert power == pytest.approx(0.8, abs=0.012)
    k = np.array([2, 3, 5, 10])
    assert np.all(np.diff(stats.detectable_two_sample_difference(0.1, k)) < 0)
    assert np.isnan(stats.detectable_two_sample_difference(0.1, 1))
    assert np.isnan(stats.detectable_two_sample_difference(0.0, 3))
