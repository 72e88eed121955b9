"""Statistics of success rates: Wilson intervals and paired comparisons of matched episodes, and
the seed-level statistics over per-seed rates (Student-t interval, Welch's test, the power of a
two-sample t-test).

Every function takes counts (or per-seed means, SDs and counts) and is vectorised over numpy
arrays, so a table of thousands of cells is one call. Rates are fractions in [0, 1]; an empty cell
(n = 0, or fewer than two seeds for a seed-level statistic) gives NaN, never 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

Z95 = float(sps.norm.ppf(0.975))  # 1.959963984540054
ALPHA = 0.05  # the significance level that marks a difference in the tables


def wilson_interval(
    k: np.ndarray | int, n: np.ndarray | int, z: float = Z95
) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (lo, hi) of a binomial proportion k/n; NaN where n = 0."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k / n
        denom = 1.0 + z**2 / n
        centre = (p + z**2 / (2 * n)) / denom
        half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    lo, hi = np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)
    empty = n <= 0
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


def rate(k: np.ndarray | int, n: np.ndarray | int) -> np.ndarray:
    """k / n, NaN where n = 0."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n > 0, k / n, np.nan)


def mcnemar_exact(b: np.ndarray | int, c: np.ndarray | int) -> np.ndarray:
    """Two-sided exact McNemar p-value from the discordant counts of matched pairs.

    b = pairs where only the first run succeeded, c = pairs where only the second did. Under the
    null each discordant pair is a fair coin, so p = min(1, 2 * P[Binom(b + c, 1/2) <= min(b, c)]);
    with no discordant pair p = 1.
    """
    b, c = np.asarray(b, dtype=float), np.asarray(c, dtype=float)
    n = b + c
    p = 2.0 * sps.binom.cdf(np.minimum(b, c), n, 0.5)
    return np.where(n > 0, np.minimum(p, 1.0), 1.0)


def paired_difference_interval(
    a: np.ndarray | int,
    b: np.ndarray | int,
    c: np.ndarray | int,
    n: np.ndarray | int,
    z: float = Z95,
) -> tuple[np.ndarray, np.ndarray]:
    """Newcombe's hybrid score interval (method 10, 1998) for p1 - p2 on paired binary data.

    Over n matched pairs: a = both succeeded, b = only the first, c = only the second (so the
    first run's rate is (a + b) / n and the second's (a + c) / n). The interval combines the two
    marginal Wilson intervals ("square and add") with the continuity-corrected phi correlation of
    the pairs; NaN where n = 0.
    """
    a, b, c, n = (np.asarray(x, dtype=float) for x in (a, b, c, n))
    d = n - a - b - c
    p1, p2 = rate(a + b, n), rate(a + c, n)
    l1, u1 = wilson_interval(a + b, n, z)
    l2, u2 = wilson_interval(a + c, n, z)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = np.sqrt((a + b) * (c + d) * (a + c) * (b + d))
        cross = a * d - b * c
        # Continuity correction of phi: shrink a positive cross product by n/2, never below 0.
        corrected = np.where(cross > n / 2, cross - n / 2, np.where(cross >= 0, 0.0, cross))
        phi = np.where(denom > 0, corrected / denom, 0.0)
        lo_sq = (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2
        hi_sq = (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2
    delta = p1 - p2
    lo = delta - np.sqrt(np.maximum(lo_sq, 0.0))
    hi = delta + np.sqrt(np.maximum(hi_sq, 0.0))
    return np.clip(lo, -1.0, 1.0), np.clip(hi, -1.0, 1.0)


@dataclass(frozen=True)
class PairedComparison:
    """A run against the default run over matched episodes (same variant, arm and seed)."""

    n_pairs: int
    """Matched pairs where neither episode ended in an error."""
    both: int
    """Pairs where both runs succeeded."""
    only_run: int
    """Discordant pairs where only the run succeeded (McNemar's b)."""
    only_default: int
    """Discordant pairs where only the default succeeded (McNemar's c)."""
    delta: float
    """Paired difference of success rates, (b - c) / n_pairs; NaN without pairs."""
    ci_low: float
    """Lower end of Newcombe's 95 % interval of delta."""
    ci_high: float
    """Upper end of Newcombe's 95 % interval of delta."""
    p_value: float
    """Two-sided exact McNemar p-value."""

    @property
    def significant(self) -> bool:
        """p < ALPHA."""
        return self.p_value < ALPHA


def compare_paired(both: int, only_run: int, only_default: int, n_pairs: int) -> PairedComparison:
    """One PairedComparison from the counts of a 2x2 table of matched pairs."""
    lo, hi = paired_difference_interval(both, only_run, only_default, n_pairs)
    return PairedComparison(
        n_pairs=n_pairs,
        both=both,
        only_run=only_run,
        only_default=only_default,
        delta=float(rate(only_run - only_default, n_pairs)),
        ci_low=float(lo),
        ci_high=float(hi),
        p_value=float(mcnemar_exact(only_run, only_default)),
    )


def detectable_paired_difference(
    n_pairs: np.ndarray | float,
    discordance: np.ndarray | float,
    alpha: float = ALPHA,
    power: float = 0.8,
) -> np.ndarray:
    """Smallest paired difference |p1 - p2| a two-sided McNemar test detects with `power`.

    A table is only as informative as the differences it can resolve, so the report states this
    beside its Δ columns. Connor's (1987) normal approximation gives the pairs a McNemar test
    needs for a difference d when a fraction psi of the pairs is discordant:

        n = ((z_a * sqrt(psi) + z_b * sqrt(psi - d^2)) / d)^2,  z_a = z(1 - alpha/2), z_b = z(power)

    Solved for d (a quadratic in d once the root is isolated; the root with sqrt(n) d >= z_a
    sqrt(psi), where the power is above one half):

        d = sqrt(psi) * (z_a sqrt(n) + z_b sqrt(n + z_b^2 - z_a^2)) / (n + z_b^2)

    A difference can never exceed the discordant share (|b - c| / n <= (b + c) / n), so where the
    solution is above psi, or n is below z_a^2 - z_b^2, no difference reaches the power: +inf.
    NaN where n <= 0 or psi <= 0 (nothing to say without pairs or without discordance).
    Vectorised over n_pairs and discordance.
    """
    n, psi = np.asarray(n_pairs, dtype=float), np.asarray(discordance, dtype=float)
    z_a, z_b = float(sps.norm.ppf(1 - alpha / 2)), float(sps.norm.ppf(power))
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = n + z_b**2 - z_a**2
        d = np.sqrt(psi) * (z_a * np.sqrt(n) + z_b * np.sqrt(spread)) / (n + z_b**2)
    reachable = (spread >= 0) & (d <= psi)
    return np.where((n <= 0) | (psi <= 0), np.nan, np.where(reachable, d, np.inf))


# -- seed-level statistics: the training seed is the replicate -----------------------------------


def t_interval(
    mean: np.ndarray | float,
    sd: np.ndarray | float,
    k: np.ndarray | int,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray]:
    """Student-t interval of a mean over k replicates with sample SD `sd` (ddof 1):
    mean -+ t(1 - (1 - confidence) / 2, k - 1) sd / sqrt(k), as scipy.stats.t.interval; NaN where
    k < 2 (one replicate says nothing about its own variance). Not clipped."""
    mean, sd, k = (np.asarray(x, dtype=float) for x in (mean, sd, k))
    ok = k >= 2
    df = np.where(ok, k - 1, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        half = sps.t.ppf(0.5 + confidence / 2, df) * sd / np.sqrt(np.where(ok, k, 1.0))
    return np.where(ok, mean - half, np.nan), np.where(ok, mean + half, np.nan)


@dataclass(frozen=True)
class WelchComparison:
    """Welch's unequal-variance t-test of mean1 - mean2 over two sets of replicates (arrays)."""

    delta: np.ndarray
    """mean1 - mean2."""
    ci_low: np.ndarray
    """Lower end of the Welch interval, delta - t(df) se."""
    ci_high: np.ndarray
    """Upper end of the Welch interval."""
    df: np.ndarray
    """Welch–Satterthwaite degrees of freedom."""
    p_value: np.ndarray
    """Two-sided p-value; NaN where a side has fewer than two replicates or both SDs are 0."""


def welch_test(
    mean1: np.ndarray | float,
    sd1: np.ndarray | float,
    k1: np.ndarray | int,
    mean2: np.ndarray | float,
    sd2: np.ndarray | float,
    k2: np.ndarray | int,
    confidence: float = 0.95,
) -> WelchComparison:
    """Welch's t-test from per-side means, sample SDs (ddof 1) and replicate counts, as
    scipy.stats.ttest_ind(equal_var=False) and its confidence_interval:

        se^2 = s1^2 / k1 + s2^2 / k2,
        df = se^4 / ((s1^2 / k1)^2 / (k1 - 1) + (s2^2 / k2)^2 / (k2 - 1)),
        t = (m1 - m2) / se.

    NaN where either side has fewer than two replicates. Where both SDs are 0 the variance is not
    estimable: the interval is the point delta and p is NaN (never a significance from replicates
    that happen to agree).
    """
    m1, s1, n1, m2, s2, n2 = (np.asarray(x, dtype=float) for x in (mean1, sd1, k1, mean2, sd2, k2))
    ok = (n1 >= 2) & (n2 >= 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        v1, v2 = s1**2 / n1, s2**2 / n2
        se = np.sqrt(v1 + v2)
        df = (v1 + v2) ** 2 / (v1**2 / (n1 - 1) + v2**2 / (n2 - 1))
        estimable = ok & (se > 0)
        safe_df = np.where(estimable, df, 1.0)
        delta = m1 - m2
        half = np.where(estimable, sps.t.ppf(0.5 + confidence / 2, safe_df) * se, 0.0)
        p = 2 * sps.t.sf(np.abs(delta / np.where(estimable, se, 1.0)), safe_df)
    nan = np.full(np.broadcast(m1, n2).shape, np.nan)
    return WelchComparison(
        delta=np.where(ok, delta, nan),
        ci_low=np.where(ok, delta - half, nan),
        ci_high=np.where(ok, delta + half, nan),
        df=np.where(estimable, df, nan),
        p_value=np.where(estimable, p, nan),
    )


def detectable_two_sample_difference(
    sd: np.ndarray | float, k: np.ndarray | float, alpha: float = ALPHA, power: float = 0.8
) -> np.ndarray:
    """Smallest difference of means a two-sided two-sample t-test with k replicates per side and
    a common SD `sd` detects with `power`: the exact power of the t-test (noncentral t with
    2k - 2 degrees of freedom, noncentrality d / (sd sqrt(2 / k))) solved for d.

    With 3 replicates per side the noncentrality needed is about 3.76, so d is about 3.07 SDs
    (for 64 per side it is the textbook 0.5 SD). This is Student's test at one common SD; the
    table's stars come from Welch's test, whose estimated degrees of freedom cost power at few
    seeds (3.51 SDs at 3 v 3): the table states `bench.report.inference.
    welch_detectable_difference` at each row's own SDs. NaN where k < 2 or sd is not positive.
    Vectorised over sd and k.
    """
    sd_arr, k_arr = np.broadcast_arrays(np.asarray(sd, dtype=float), np.asarray(k, dtype=float))
    out = np.full(sd_arr.shape, np.nan)
    for index in np.ndindex(sd_arr.shape):
        s, n = float(sd_arr[index]), float(k_arr[index])
        if n >= 2 and s > 0:
            out[index] = _noncentrality(2 * n - 2, alpha, power) * s * np.sqrt(2 / n)
    return out


def _noncentrality(df: float, alpha: float, power: float) -> float:
    """Noncentrality at which a two-sided t-test with `df` degrees of freedom has `power`."""
    from scipy.optimize import brentq

    crit = float(sps.t.ppf(1 - alpha / 2, df))

    def shortfall(nc: float) -> float:
        # The far tail is negligible where the mean is large, and scipy returns NaN for it there.
        far = float(np.nan_to_num(sps.nct.cdf(-crit, df, nc), nan=0.0))
        return float(sps.nct.sf(crit, df, nc)) + far - power

    return float(brentq(shortfall, 0.0, 30.0, xtol=1e-10))
