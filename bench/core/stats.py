"""Statistics of success rates: Wilson intervals and paired comparisons of matched episodes.

Every function takes counts and is vectorised over numpy arrays, so a table of thousands of cells
is one call. Rates are fractions in [0, 1]; an empty cell (n = 0) gives NaN, never 0.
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
