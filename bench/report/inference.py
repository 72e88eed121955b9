"""The inference behind the table's marks: corrections for multiplicity, the power of Welch's
test at each row's own SDs, and the comparison of one checkpoint with a row's seeds.

- Multiplicity. A table tests dozens of Δ at α = 0.05, a verdict page over a hundred; about one
  in twenty null Δ is starred by chance. `holm` (Holm 1979: the family-wise error rate, for a
  family of headline claims) and `benjamini_hochberg` (Benjamini & Hochberg 1995: the false
  discovery rate, for a page of cells) adjust the p-values of one family; the table's `*` marks
  the adjusted p, and both p stand side by side.
- Power of Welch's test. The stars come from Welch's unequal-variance t-test over per-seed rates,
  whose degrees of freedom are estimated from the two sample SDs. At 3 v 3 seeds they vary
  between 2 and 4, so Student's noncentral t with 2k - 2 df overstates the power. `welch_power`
  integrates the test's exact rejection probability over the two sample variances (scaled
  chi-square, independent of the mean difference under normality) by Gauss–Legendre quadrature
  in probability space; `welch_detectable_difference` solves it for the difference detected with
  the given power at the two rows' own SDs. tests/test_report_inference.py holds it against a
  simulation of scipy's Welch test.
- One checkpoint against seeds. A row with one run (a policy of `eval`, the scripted expert) has
  no seed variance of its own. `one_vs_seeds` compares its rate x with the k per-seed rates of
  the other row (mean m, SD s) as one more draw of that row's seed distribution:
  t = (x - m) / (s sqrt(1 + 1/k)) with k - 1 df, the prediction-interval test. Its Δ is the
  difference of the two cells the table prints.

It lives in the report, not in `bench.core`, because `bench.core` is hashed into every job's key.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import stats as sps
from scipy.optimize import brentq

from bench.core.stats import ALPHA

NODES = 64
"""Gauss–Legendre nodes per sample variance in `welch_power` (64 x 64 points: the power to
about 1e-4 at 3 v 3 seeds, the worst case, against a simulation of a million draws)."""


# -- multiplicity --------------------------------------------------------------------------------


def _tested_in_order(
    p_values: np.ndarray | list[float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The p-values as floats, an all-NaN output of their shape, and the indices of the finite
    ones (the family tested) from the smallest p up."""
    p = np.asarray(p_values, dtype=float)
    tested = np.flatnonzero(np.isfinite(p))
    return p, np.full(p.shape, np.nan), tested[np.argsort(p[tested], kind="stable")]


def holm(p_values: np.ndarray | list[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values of one family (NaN entries are not tested and stay
    NaN): the i-th smallest of m p-values times (m - i + 1), made monotone, capped at 1."""
    p, out, order = _tested_in_order(p_values)
    m = len(order)
    scaled = p[order] * (m - np.arange(m))
    out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out


def benjamini_hochberg(p_values: np.ndarray | list[float]) -> np.ndarray:
    """Benjamini–Hochberg adjusted p-values (q-values) of one family (NaN entries stay NaN): the
    i-th smallest of m p-values times m / i, made monotone from the largest down, capped at 1."""
    p, out, order = _tested_in_order(p_values)
    m = len(order)
    scaled = p[order] * m / np.arange(1, m + 1)
    out[order] = np.minimum(np.minimum.accumulate(scaled[::-1])[::-1], 1.0)
    return out


CORRECTIONS = {"holm": holm, "bh": benjamini_hochberg}
CORRECTION_NAMES = {"holm": "Holm", "bh": "Benjamini–Hochberg"}


# -- Welch's test: power and detectable difference -----------------------------------------------


@functools.lru_cache(maxsize=16)
def _legendre(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes on (0, 1) and their weights (summing to 1)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return (x + 1) / 2, w / 2


@functools.lru_cache(maxsize=4096)
def _welch_critical(share: float, nu1: int, nu2: int, alpha: float) -> tuple[np.ndarray, ...]:
    """Welch's critical value in units of the true SE of the difference, at every quadrature
    point of the two sample variances, and the points' weights. `share` is the first side's part
    of the true variance of the difference, (s1^2 / k1) / (s1^2 / k1 + s2^2 / k2)."""
    q, w = _legendre(NODES)
    a = share * sps.chi2.ppf(q, nu1) / nu1  # first side's estimated variance share
    b = (1 - share) * sps.chi2.ppf(q, nu2) / nu2
    a, b = a[:, None], b[None, :]
    var = a + b
    with np.errstate(divide="ignore", invalid="ignore"):
        df = var**2 / (a**2 / nu1 + b**2 / nu2)
    critical = sps.t.ppf(1 - alpha / 2, df) * np.sqrt(var)
    return critical.ravel(), np.outer(w, w).ravel()


def _power_at(effect: float, critical: np.ndarray, weights: np.ndarray) -> float:
    """Rejection probability when the true difference is `effect` true SEs."""
    reject = sps.norm.sf(critical - effect) + sps.norm.cdf(-critical - effect)
    return float(np.dot(weights, reject))


def _share(sd1: float, k1: float, sd2: float, k2: float) -> float:
    v1, v2 = sd1**2 / k1, sd2**2 / k2
    return round(v1 / (v1 + v2), 4)  # rounded: the cache key; the power moves by < 1e-4


def welch_power(
    delta: float, sd1: float, k1: int, sd2: float, k2: int, alpha: float = ALPHA
) -> float:
    """Power of the two-sided Welch test at level alpha to detect a true difference `delta`
    between two normal samples of k1 and k2 replicates with true SDs sd1 and sd2 (NaN where a
    side has fewer than two replicates or both SDs are 0)."""
    if k1 < 2 or k2 < 2 or sd1 <= 0 and sd2 <= 0:
        return float("nan")
    se = np.sqrt(sd1**2 / k1 + sd2**2 / k2)
    critical, weights = _welch_critical(_share(sd1, k1, sd2, k2), int(k1) - 1, int(k2) - 1, alpha)
    return _power_at(abs(delta) / se, critical, weights)


@functools.lru_cache(maxsize=4096)
def _welch_effect(share: float, nu1: int, nu2: int, alpha: float, power: float) -> float:
    """The difference, in true SEs, that Welch's test detects with `power`."""
    critical, weights = _welch_critical(share, nu1, nu2, alpha)
    return float(brentq(lambda e: _power_at(e, critical, weights) - power, 0.0, 60.0,
                        xtol=1e-8))  # fmt: skip


def welch_detectable_difference(
    sd1: float, k1: float, sd2: float, k2: float, alpha: float = ALPHA, power: float = 0.8
) -> float:
    """Smallest true difference of means that the two-sided Welch test of k1 against k2
    replicates detects with `power`, at true SDs sd1 and sd2 (the rows' sample SDs stand in for
    them: a planning value, itself uncertain with few seeds). NaN where a side has fewer than two
    replicates, an SD is unknown, or both are 0."""
    values = (sd1, k1, sd2, k2)
    if any(v is None or not np.isfinite(v) for v in values) or k1 < 2 or k2 < 2:
        return float("nan")
    if sd1 <= 0 and sd2 <= 0:
        return float("nan")
    se = float(np.sqrt(sd1**2 / k1 + sd2**2 / k2))
    share = _share(sd1, k1, sd2, k2)
    return se * _welch_effect(share, int(k1) - 1, int(k2) - 1, alpha, power)


# -- one checkpoint against a row's seeds --------------------------------------------------------


def one_vs_seeds(
    value: np.ndarray | float,
    mean: np.ndarray | float,
    sd: np.ndarray | float,
    k: np.ndarray | float,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One run's rate `value` against a row's k per-seed rates (mean, SD ddof 1), the run taken
    as one more seed of that row's distribution: Δ = value - mean, its interval
    Δ ± t(k - 1) s sqrt(1 + 1/k) and the two-sided p of t = Δ / (s sqrt(1 + 1/k)). Vectorised;
    NaN where k < 2; where s = 0 the interval is the point Δ and p is NaN (as Welch's)."""
    x, m, s, n = (np.asarray(v, dtype=float) for v in (value, mean, sd, k))
    ok = n >= 2
    df = np.where(ok, n - 1, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = s * np.sqrt(1 + 1 / np.where(ok, n, 1.0))
        estimable = ok & (se > 0)
        delta = x - m
        half = np.where(estimable, sps.t.ppf(0.5 + confidence / 2, df) * se, 0.0)
        p = 2 * sps.t.sf(np.abs(delta / np.where(estimable, se, 1.0)), df)
    nan = np.full(np.broadcast(x, n).shape, np.nan)
    return (np.where(ok, delta, nan), np.where(ok, delta - half, nan),
            np.where(ok, delta + half, nan), np.where(estimable, p, nan))  # fmt: skip


@functools.lru_cache(maxsize=256)
def _t_noncentrality(df: int, alpha: float, power: float) -> float:
    """Noncentrality at which a two-sided t-test with `df` degrees of freedom has `power`."""
    crit = float(sps.t.ppf(1 - alpha / 2, df))

    def shortfall(nc: float) -> float:
        far = float(np.nan_to_num(sps.nct.cdf(-crit, df, nc), nan=0.0))
        return float(sps.nct.sf(crit, df, nc)) + far - power

    return float(brentq(shortfall, 0.0, 60.0, xtol=1e-10))


def one_vs_seeds_detectable(
    sd: float, k: float, alpha: float = ALPHA, power: float = 0.8
) -> float:
    """Smallest difference `one_vs_seeds` detects with `power` (exact: noncentral t with k - 1
    df, noncentrality Δ / (s sqrt(1 + 1/k))); NaN where k < 2 or s is not positive."""
    if sd is None or not np.isfinite(sd) or sd <= 0 or k < 2:
        return float("nan")
    return _t_noncentrality(int(k) - 1, alpha, power) * sd * float(np.sqrt(1 + 1 / k))
