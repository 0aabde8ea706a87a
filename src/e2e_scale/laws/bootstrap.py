"""Bootstrap intervals for fitted laws: resample seeds and fitting points, refit all replicates at once.

The paper reports point estimates only and notes its estimators "tend to be optimistic"; with six to ten
points per curve the honest answer carries a wide interval. Each replicate (1) draws every rung's value
from evaluate's own bootstrap of it over the test samples (replicate b of evaluate for replicate b here,
so the rungs, evaluated on the same samples, stay paired), where the curve carries those draws, (2)
resamples the seeds, when a curve has several, and averages them per rung, then (3) resamples the fitting
points with replacement (``pairs``, at least 3 distinct rungs) or the fit's log residuals
(``residual``). All replicates are refitted together with :func:`e2e_scale.laws.fitting.refit_batch`,
warm-started from the point estimate.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from e2e_scale.laws import reference
from e2e_scale.laws.fitting import MIN_POINTS, FitResult, refit_batch
from e2e_scale.laws.settings import BOOTSTRAP_METHODS as METHODS
from e2e_scale.laws.settings import BootstrapSpec

__all__ = [
    "METHODS",
    "BootstrapFit",
    "BootstrapSpec",
    "bootstrap_fit",
    "interval",
    "resample",
    "rung_intervals",
    "rung_values",
]


@dataclass
class BootstrapFit:
    """Replicate parameters (B, p) of one fit and which replicates converged."""

    point: FitResult
    theta: np.ndarray
    ok: np.ndarray

    @property
    def n_ok(self) -> int:
        return int(self.ok.sum())

    @property
    def good(self) -> np.ndarray:
        return self.theta[self.ok]

    def params(self) -> dict[str, np.ndarray]:
        return self.point.estimator.params_batch(self.good) if self.n_ok else {}


def _pairs_weights(rng: np.random.Generator, B: int, n: int) -> np.ndarray:
    """Multinomial counts per replicate, redrawn where fewer than 3 distinct rungs were picked."""
    w = np.zeros((B, n))
    todo = np.arange(B)
    for _ in range(50):
        idx = rng.integers(0, n, size=(todo.size, n))
        counts = np.zeros((todo.size, n))
        np.add.at(counts, (np.repeat(np.arange(todo.size), n), idx.ravel()), 1.0)
        fine = (counts > 0).sum(axis=1) >= min(MIN_POINTS, n)
        w[todo[fine]] = counts[fine]
        todo = todo[~fine]
        if todo.size == 0:
            break
    w[todo] = 1.0
    return w


def rung_values(
    per_seed: np.ndarray, B: int, rng: np.random.Generator, draws: np.ndarray | None = None
) -> np.ndarray:
    """(B, n) replicate values of the rungs of ``per_seed`` (S, n): each seed's value drawn from its
    evaluate replicates ``draws`` (S, n, R; replicate b uses draw b mod R, NaN: the value itself), then
    the seeds resampled with replacement and averaged. Without draws and with one seed: the values."""
    S, n = per_seed.shape
    mean = np.nanmean(per_seed, axis=0)
    if draws is not None and draws.shape[-1] > 0:
        base = np.moveaxis(draws[:, :, np.arange(B) % draws.shape[-1]], -1, 0)  # (B, S, n)
        base = np.where(np.isfinite(base) & (base > 0), base, per_seed[None])
    else:
        base = np.broadcast_to(per_seed, (B, S, n))
    if S > 1:
        pick = rng.integers(0, S, size=(B, S))
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a rung no picked seed has: NaN, then the mean
            Y = np.nanmean(np.take_along_axis(base, pick[:, :, None], axis=1), axis=1)
    else:
        Y = np.array(base[:, 0, :])
    return np.where(np.isfinite(Y), Y, mean)


def rung_intervals(
    per_seed: np.ndarray, level: float, B: int, rng: np.random.Generator, draws: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(n,) lower and upper ends of each rung's value interval, from exactly the resampling the fits use
    (:func:`rung_values`), NaN where the value has no spread (one seed and no draws), and the (B, n)
    replicate values themselves (None when B = 0), from which paired rung differences follow."""
    if B <= 0:
        nan = np.full(per_seed.shape[1], np.nan)
        return nan, nan, None
    Y = rung_values(per_seed, B, rng, draws)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(Y, [a, 1.0 - a], axis=0, method="inverted_cdf")
    flat = np.ptp(Y, axis=0) == 0
    return np.where(flat, np.nan, lo), np.where(flat, np.nan, hi), Y


def resample(
    per_seed: np.ndarray,
    point: FitResult,
    spec: BootstrapSpec,
    rng: np.random.Generator,
    draws: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Replicate data: ``log_y`` (B, n) and ``weights`` (B, n) for the rungs of ``per_seed`` (S, n), each
    rung's value drawn from ``draws`` (S, n, R: evaluate's replicates) where given."""
    B = spec.replicates
    n = per_seed.shape[1]
    logY = np.log(rung_values(per_seed, B, rng, draws))
    if spec.method == "residual":
        fitted = np.log(point.estimator.predict(point.theta, point.x))
        resid = logY - fitted
        resid -= resid.mean(axis=1, keepdims=True)
        idx = rng.integers(0, n, size=(B, n))
        return fitted + np.take_along_axis(resid, idx, axis=1), np.ones((B, n))
    return logY, _pairs_weights(rng, B, n)


def bootstrap_fit(
    point: FitResult,
    per_seed: np.ndarray,
    spec: BootstrapSpec,
    rng: np.random.Generator,
    draws: np.ndarray | None = None,
) -> BootstrapFit:
    """Refit ``point``'s law to ``spec.replicates`` resamples of the rungs in ``per_seed`` (S, n), their
    values drawn from evaluate's replicates ``draws`` (S, n, R) where given."""
    if spec.replicates <= 0:
        return BootstrapFit(point, np.empty((0, point.estimator.n_params)), np.zeros(0, bool))
    log_y, w = resample(per_seed, point, spec, rng, draws)
    if point.name == "average":
        from e2e_scale.laws.averaging import refit_ensemble_batch

        theta, ok = refit_ensemble_batch(point, log_y, w)
        return BootstrapFit(point, theta, ok)
    if point.objective == "reference" and point.estimator.name in reference.LHS_FORMS:
        theta, ok = reference.refit_reference_batch(point.estimator, point.theta, point.x, log_y, w)
        return BootstrapFit(point, theta, ok)
    y_max = float(max(np.max(point.y), np.exp(log_y.max())))
    theta, ok = refit_batch(
        point.estimator, point.theta, np.log(point.x), log_y, w, y_max, max_iter=200, tol=1e-7
    )
    return BootstrapFit(point, theta, ok)


def interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    """Percentile interval; infinite samples (unreachable targets) sort last, giving an unbounded end."""
    s = np.asarray(samples, float)
    s = s[~np.isnan(s)]
    if s.size == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(s, [a, 1.0 - a], method="inverted_cdf")
    return float(lo), float(hi)
