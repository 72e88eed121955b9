"""Statistics against scipy and published worked examples."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from bench import stats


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
