"""The ridge probe against scikit-learn, its lambda grid, and the shuffled-pairing sanity row."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Ridge as SkRidge

from bench.analysis.diagnostics import shuffle_pairs
from bench.analysis.ridge import ACTION_GRID, FEATURE_GRID, Ridge, probe


def _data(n: int, p: int, q: int, seed: int = 0, noise: float = 1.0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, p)) * rng.uniform(0.5, 3, p) + rng.normal(size=p)
    w = rng.normal(size=(p, q)) / np.sqrt(p)
    y = x @ w + noise * rng.normal(size=(n, q)) + rng.normal(size=q)
    return x, y


@pytest.mark.parametrize("n,p", [(120, 15), (40, 300)], ids=["primal", "dual"])
@pytest.mark.parametrize("lam", [1e-3, 1.0, 1e3])
def test_ridge_matches_sklearn(n: int, p: int, lam: float) -> None:
    x, y = _data(n, p, 5)
    x_new, _ = _data(30, p, 5, seed=1)
    ours = Ridge.fit(x, y)
    assert ours.dual == (p > n)
    reference = SkRidge(alpha=lam).fit(x, y).predict(x_new)
    np.testing.assert_allclose(ours.predict(x_new, lam), reference, atol=1e-6, rtol=0)


def test_wide_float32_inputs_match_sklearn() -> None:
    """Fields arrive as float32 and wider than a column block; the dual stays exact."""
    x, y = _data(60, 9000, 3)
    x32 = x.astype(np.float32)
    reference = SkRidge(alpha=10.0).fit(x32.astype(np.float64), y).predict(x32[:7])
    np.testing.assert_allclose(Ridge.fit(x32, y).predict(x32[:7], 10.0), reference, atol=1e-6)


@pytest.mark.parametrize("n,p", [(150, 20), (30, 80)], ids=["primal", "dual"])
def test_grid_r2_equals_direct_r2(n: int, p: int) -> None:
    """The r x r shortcut gives the same R^2 as predicting and summing, about the train mean."""
    x, y = _data(n, p, 4)
    x_eval, y_eval = _data(25, p, 4, seed=2)
    model = Ridge.fit(x, y)
    fast = model.r2([(x_eval, y_eval)], FEATURE_GRID)[0]
    sst = np.square(y_eval - y.mean(0)).sum()
    direct = [
        1 - np.square(y_eval - model.predict(x_eval, lam)).sum() / sst for lam in FEATURE_GRID
    ]
    np.testing.assert_allclose(fast, direct, atol=1e-9)


def test_grids_follow_the_protocol() -> None:
    assert len(ACTION_GRID) == len(FEATURE_GRID) == 17
    np.testing.assert_allclose([ACTION_GRID[0], ACTION_GRID[-1]], [1e-4, 1e4])
    np.testing.assert_allclose([FEATURE_GRID[0], FEATURE_GRID[-1]], [1e-3, 1e5])


def test_probe_picks_lambda_on_validation() -> None:
    x, y = _data(200, 30, 3, noise=4.0)
    train, val, test = (x[:120], y[:120]), (x[120:160], y[120:160]), (x[160:], y[160:])
    result = probe(train, val, test, ACTION_GRID)
    model = Ridge.fit(*train)
    val_scores, test_scores = model.r2([val, test], ACTION_GRID)
    best = int(np.argmax(val_scores))
    assert result.lam == ACTION_GRID[best]
    assert result.r2_val == pytest.approx(val_scores[best])
    assert result.r2_test == pytest.approx(test_scores[best])


@pytest.mark.parametrize("seed", range(3))
def test_shuffled_pairing_collapses_r2(seed: int) -> None:
    """At the protocol's size (2,048 samples, 60/20/20), shuffling the pairs within each split
    takes a clearly readable target to R^2 <= 0."""
    x, y = _data(2048, 64, 128, seed=seed, noise=1.0)
    split = np.array(["train"] * 1229 + ["val"] * 410 + ["test"] * 409)

    def parts(target):
        return [(x[split == s], target[split == s]) for s in ("train", "val", "test")]

    assert probe(*parts(y), ACTION_GRID).r2_test > 0.3
    shuffled = shuffle_pairs(y, split, seed)
    assert sorted(map(tuple, shuffled[split == "val"])) == sorted(map(tuple, y[split == "val"]))
    assert probe(*parts(shuffled), ACTION_GRID).r2_test <= 0.0


@pytest.mark.parametrize("n,p", [(150, 20), (30, 80)], ids=["primal", "dual"])
def test_sample_errors_sum_to_the_probe_r2(n: int, p: int) -> None:
    x, y = _data(n, p, 4)
    x_eval, y_eval = _data(25, p, 4, seed=2)
    model = Ridge.fit(x, y)
    sse, sst = model.sample_errors(x_eval, y_eval, 10.0)
    r2 = model.r2([(x_eval, y_eval)], np.array([10.0]))[0, 0]
    assert sse.shape == sst.shape == (25,)
    assert 1 - sse.sum() / sst.sum() == pytest.approx(r2, abs=1e-9)


def test_episode_bootstrap_interval_brackets_r2_and_narrows_with_episodes() -> None:
    """Resampling whole episodes: the interval holds the point estimate, and 10x the episodes
    of the same process give a clearly narrower one."""
    x, y = _data(2000, 10, 2, noise=2.0)
    train, val = (x[:600], y[:600]), (x[600:800], y[600:800])

    def width(test_rows: int, rows_per_episode: int) -> float:
        test = (x[800 : 800 + test_rows], y[800 : 800 + test_rows])
        groups = np.arange(test_rows) // rows_per_episode
        result = probe(train, val, test, ACTION_GRID, test_groups=groups)
        lo, hi = result.r2_test_ci
        assert lo <= result.r2_test <= hi
        return hi - lo

    assert width(1200, 10) < 0.6 * width(120, 10)
    assert probe(train, val, (x[800:], y[800:]), ACTION_GRID).r2_test_ci is None
