"""Exact ridge probes: one eigendecomposition, every lambda of a grid, R^2 on any split.

With centred training inputs Xc (n x p) and targets Yc (n x q), both solutions share one form:

- primal (p <= n): Xc^T Xc = V S V^T, W(lam) = V (S + lam)^-1 V^T Xc^T Yc;
- dual (p > n, "wide"): Xc Xc^T = U S U^T, predictions K_e U (S + lam)^-1 U^T Yc with
  K_e = (X_e - mean) Xc^T; exact, and it never forms a p x p matrix.

Either way predictions on new inputs are B diag(1 / (s + lam)) C + mean_y with B (n_e x r) and
C (r x q) fixed, so the SSE of every lambda follows from r x r products: SSE = |Y|^2 - 2 d.g +
d^T (G o P) d with G = B^T B, P = C C^T, g = rowsum((B^T Y) o C). The intercept is not penalised
(both sides are centred by the training means), as in scikit-learn's `Ridge`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_COLUMNS = 8192  # columns of X or Y handled per block, to bound memory on wide fields


def log_grid(low: float, high: float, points: int = 17) -> np.ndarray:
    """`points` values evenly spaced in log10 from `low` to `high`."""
    return np.logspace(np.log10(low), np.log10(high), points)


ACTION_GRID = log_grid(1e-4, 1e4)  # teacher -> action probes
FEATURE_GRID = log_grid(1e-3, 1e5)  # spatial and future-field probes


def _blocks(width: int):
    for start in range(0, width, _COLUMNS):
        yield slice(start, min(width, start + _COLUMNS))


def _cross(a: np.ndarray, a_mean: np.ndarray, b: np.ndarray, b_mean: np.ndarray) -> np.ndarray:
    """(a - a_mean) (b - b_mean)^T in float64, accumulated over column blocks."""
    out = np.zeros((len(a), len(b)))
    for cols in _blocks(a.shape[1]):
        out += (a[:, cols] - a_mean[cols]) @ (b[:, cols] - b_mean[cols]).T
    return out


@dataclass
class Ridge:
    """A ridge regression fitted on training data, for every lambda at once."""

    x_mean: np.ndarray
    y_mean: np.ndarray
    eigvals: np.ndarray
    basis: np.ndarray  # primal: V [p, r]; dual: U [n, r]
    dual: bool
    x_train: np.ndarray
    y_train: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray) -> Ridge:
        """x [n, p], y [n, q] (or [n]); any float dtype, computed in float64."""
        x, y = np.asarray(x), np.asarray(y)
        y = y[:, None] if y.ndim == 1 else y
        if len(x) != len(y) or len(x) < 2:
            raise ValueError(f"ridge needs >= 2 paired rows, got x {x.shape} and y {y.shape}")
        x_mean, y_mean = x.mean(0, dtype=np.float64), y.mean(0, dtype=np.float64)
        dual = x.shape[1] > x.shape[0]
        if dual:
            gram = _cross(x, x_mean, x, x_mean)
        else:
            xc = x.astype(np.float64) - x_mean
            gram = xc.T @ xc
        eigvals, basis = np.linalg.eigh(gram)
        return cls(x_mean, y_mean, np.clip(eigvals, 0.0, None), basis, dual, x, y)

    def _project(self, x: np.ndarray) -> np.ndarray:
        """B [n_e, r] for new inputs."""
        if self.dual:
            return _cross(np.asarray(x), self.x_mean, self.x_train, self.x_mean) @ self.basis
        return (np.asarray(x, np.float64) - self.x_mean) @ self.basis

    def _coef(self, cols: slice) -> np.ndarray:
        """C [r, |cols|] for a block of output columns."""
        yc = self.y_train[:, cols].astype(np.float64) - self.y_mean[cols]
        if self.dual:
            return self.basis.T @ yc
        xc = self.x_train.astype(np.float64) - self.x_mean
        return self.basis.T @ (xc.T @ yc)

    def predict(self, x: np.ndarray, lam: float) -> np.ndarray:
        """float64 [n_e, q] predictions at one lambda."""
        scaled = self._project(x) / (self.eigvals + lam)
        out = np.empty((len(x), len(self.y_mean)))
        for cols in _blocks(len(self.y_mean)):
            out[:, cols] = scaled @ self._coef(cols) + self.y_mean[cols]
        return out

    def sample_errors(
        self, x: np.ndarray, y: np.ndarray, lam: float, projected: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per row of an eval set: (squared error at lambda, squared deviation from the training
        mean), each summed over the output columns, so that R^2 = 1 - sum(sse) / sum(sst).
        `projected` is `_project(x)` when the caller already has it."""
        scaled = (self._project(x) if projected is None else projected) / (self.eigvals + lam)
        y = np.asarray(y)
        y = y[:, None] if y.ndim == 1 else y
        sse, sst = np.zeros(len(y)), np.zeros(len(y))
        for cols in _blocks(len(self.y_mean)):
            yc = y[:, cols].astype(np.float64) - self.y_mean[cols]
            sse += np.square(yc - scaled @ self._coef(cols)).sum(1)
            sst += np.square(yc).sum(1)
        return sse, sst

    def r2(
        self,
        evals: list[tuple[np.ndarray, np.ndarray]],
        lambdas: np.ndarray,
        projected: list[np.ndarray] | None = None,
    ) -> np.ndarray:
        """[len(evals), len(lambdas)]: R^2 = 1 - SSE/SST of each eval set (x, y) at each lambda,
        SST taken about the training mean, pooled over all output columns. `projected` holds
        `_project(x)` of each eval set when the caller already has them."""
        if projected is None:
            projected = [self._project(x) for x, _ in evals]
        r = len(self.eigvals)
        p = np.zeros((r, r))
        g = [np.zeros(r) for _ in evals]
        sst = np.zeros(len(evals))
        for cols in _blocks(len(self.y_mean)):
            coef = self._coef(cols)
            p += coef @ coef.T
            for i, ((_, y), b) in enumerate(zip(evals, projected, strict=True)):
                y = np.asarray(y)
                yc = (y[:, None] if y.ndim == 1 else y)[:, cols].astype(np.float64) - self.y_mean[
                    cols
                ]
                g[i] += np.einsum("rq,rq->r", b.T @ yc, coef)
                sst[i] += np.square(yc).sum()
        out = np.empty((len(evals), len(lambdas)))
        for i, b in enumerate(projected):
            gp = (b.T @ b) * p
            for j, lam in enumerate(lambdas):
                d = 1.0 / (self.eigvals + lam)
                sse = max(sst[i] - 2 * d @ g[i] + d @ gp @ d, 0.0)
                out[i, j] = 1.0 - sse / sst[i] if sst[i] > 0 else np.nan
        return out


@dataclass
class ProbeResult:
    """One probe: lambda chosen on validation, R^2 on test at that lambda, and (when the test
    rows' episodes are given) a 95 % bootstrap interval of the test R^2 over test episodes."""

    r2_test: float
    r2_val: float
    lam: float
    dual: bool
    r2_test_ci: tuple[float, float] | None = None


def probe(
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray],
    lambdas: np.ndarray,
    test_groups: np.ndarray | None = None,
) -> ProbeResult:
    """Fits on train, picks the lambda of best validation R^2, reports test R^2 there.

    `test_groups` (one episode id per test row) adds the interval: test rows of one episode are
    not independent, so whole episodes are resampled (the fitted probe stays fixed)."""
    model = Ridge.fit(*train)
    # Projecting onto the training basis is the costly part for wide inputs: done once per set.
    projected = [model._project(val[0]), model._project(test[0])]
    scores = model.r2([val, test], lambdas, projected)
    best = int(np.nanargmax(scores[0]))
    ci = None
    if test_groups is not None:
        sse, sst = model.sample_errors(*test, float(lambdas[best]), projected[1])
        ci = episode_bootstrap_r2(sse, sst, test_groups)
    return ProbeResult(
        float(scores[1, best]), float(scores[0, best]), float(lambdas[best]), model.dual, ci
    )


def episode_bootstrap_r2(
    sse: np.ndarray, sst: np.ndarray, groups: np.ndarray, draws: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile interval of R^2 = 1 - sum(sse) / sum(sst) when whole groups (episodes)
    are drawn with replacement."""
    _, index = np.unique(np.asarray(groups), return_inverse=True)
    k = int(index.max()) + 1
    sse_g, sst_g = np.bincount(index, sse, k), np.bincount(index, sst, k)
    pick = np.random.default_rng(seed).integers(0, k, size=(draws, k))
    r2 = 1.0 - sse_g[pick].sum(1) / np.maximum(sst_g[pick].sum(1), 1e-300)
    lo, hi = np.percentile(r2, [2.5, 97.5])
    return float(lo), float(hi)
