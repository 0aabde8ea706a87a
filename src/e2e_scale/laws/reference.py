"""The reference objective: each law fitted in the form Alabdulmohsin et al. (NeurIPS 2022) fit it.

Their code (google-research ``revisiting_neural_scaling_laws``, the one the paper cites) writes every law as
``g(y) = f(x)`` with ``f = beta x^c`` and minimises ``sum (ln g(y_i) - ln f(x_i))^2``:

- M2: ``g = y - eps_inf``; M4: ``g = (y - eps_inf) / (eps_0 - y)^alpha``; both with the projection
  ``0 <= eps_inf <= min y - 1e-3`` and ``eps_0 >= max y + 1e-3``;
- M1 and M3 have ``g = y``: the same objective as ours (``log``), so they are fitted by :func:`fit` alone.

This residual lives in the space of the *excess* error, where a point just above eps_inf weighs heavily;
ours (``log``) measures every point by its own relative error. We solve the reference objective with
scipy's bounded trust-region least squares (analytic Jacobian) from the estimator's start grid instead of
the reference's alternating regression / Newton steps: the objective and the constraints are theirs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from e2e_scale.laws.errors import FitFailedError, StartOutcomes
from e2e_scale.laws.estimators import C_MAX, C_MIN, Estimator

#: the reference code's ERR_MARGIN: eps_inf stays this far below min y, eps_0 this far above max y
MARGIN = 1e-3
#: estimators whose left-hand side differs from y (the others are fitted with the log objective)
LHS_FORMS = ("M2", "M4")
Z_NAMES = {"M2": ("ln_beta", "c", "eps_inf"), "M4": ("ln_beta", "c", "eps_inf", "eps_0", "ln_alpha")}


@dataclass
class ReferenceFit:
    theta: np.ndarray  # in the estimator's own optimiser space (predict/invert/bootstrap use it)
    cost: float
    n_starts: int
    n_converged: int
    failed: list[str]
    at_bounds: list[str]
    nfev: int


def _bounds(name: str, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box of the natural parameters z: the reference's eps_inf <= min y - m, eps_0 >= max y + m."""
    y_min, y_max = float(np.min(y)), float(np.max(y))
    e_hi = y_min - min(MARGIN, 0.5 * y_min)
    if name == "M2":
        return np.array([-50.0, -C_MAX, 0.0]), np.array([50.0, -C_MIN, e_hi])
    e0_lo = y_max + MARGIN
    return (
        np.array([-50.0, -C_MAX, 0.0, e0_lo, np.log(1e-2)]),
        np.array([50.0, -C_MIN, e_hi, max(10.0 * y_max, 2.0 * e0_lo), np.log(10.0)]),
    )


def _residual(
    name: str, lx: np.ndarray, y: np.ndarray, sw: np.ndarray
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``sqrt(w) (ln g(y) - ln beta - c ln x)`` and its Jacobian in z."""

    def fun(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b, c, e = z[0], z[1], z[2]
        ones = np.ones_like(lx)
        r = np.log(y - e) - b - c * lx
        cols = [-ones, -lx, -1.0 / (y - e)]
        if name == "M4":
            e0, alpha = z[3], np.exp(z[4])
            le0 = np.log(e0 - y)
            r = r - alpha * le0
            cols += [-alpha / (e0 - y), -alpha * le0]
        return sw * r, sw[:, None] * np.stack(cols, axis=1)

    return fun


def to_z(est: Estimator, theta: np.ndarray) -> np.ndarray:
    p = est.params(theta)
    z = [np.log(p["beta"]), p["c"], p["eps_inf"]]
    if est.name == "M4":
        z += [p["eps_0"], np.log(p["alpha"])]
    return np.array(z)


def to_theta(est: Estimator, z: np.ndarray) -> np.ndarray:
    p = {"beta": float(np.exp(z[0])), "c": float(z[1]), "eps_inf": float(z[2])}
    if est.name == "M4":
        p |= {"eps_0": float(z[3]), "alpha": float(np.exp(z[4]))}
    return est.theta(p)


def fit_reference(
    est: Estimator,
    x: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    starts: Sequence[np.ndarray] | None = None,
) -> ReferenceFit:
    """Minimise the reference objective for M2 or M4 on clean points; best of the start grid."""
    lo, hi = _bounds(est.name, y)
    fun = _residual(est.name, np.log(x), y, np.sqrt(w))
    grid = list(starts) if starts is not None else est.starts(x, y)
    zs = [to_z(est, np.asarray(s, float)) for s in grid]
    # the reference's own initialisation: eps_inf at its upper limit, eps_0 at its lower one
    ref0 = np.array([0.0, -0.5, hi[2]] + ([lo[3], 0.0] if est.name == "M4" else []))
    zs.append(ref0)
    span = hi - lo
    outcomes, nfev = StartOutcomes(), 0
    for i, z0 in enumerate(zs):
        z0 = np.clip(np.where(np.isfinite(z0), z0, 0.5 * (lo + hi)), lo + 1e-9 * span, hi - 1e-9 * span)
        try:
            with np.errstate(all="ignore"):
                res = least_squares(
                    lambda z: fun(z)[0],
                    z0,
                    jac=lambda z: fun(z)[1],
                    bounds=(lo, hi),
                    method="trf",
                    x_scale="jac",
                    ftol=1e-12,
                    xtol=1e-12,
                    gtol=1e-12,
                    max_nfev=2000,
                )
        except (ValueError, np.linalg.LinAlgError) as err:
            outcomes.fail(i, f"{type(err).__name__}: {err}")
            continue
        nfev += int(res.nfev)
        if res.status <= 0 or not np.isfinite(res.cost):
            outcomes.fail(i, str(res.message))
            continue
        outcomes.converged(res, res.cost)
    best = outcomes.best_or_raise(f"{est.name} (reference objective)", len(zs))
    tol = 1e-6 * np.maximum(span, 1e-12)
    at = [
        n
        for n, t, a, b, tl in zip(Z_NAMES[est.name], best.x, lo, hi, tol, strict=True)
        if t - a <= tl or b - t <= tl
    ]
    return ReferenceFit(
        to_theta(est, best.x), float(best.cost), len(zs), outcomes.n_ok, outcomes.failed, at, nfev
    )


def refit_reference_batch(
    est: Estimator, theta0: np.ndarray, x: np.ndarray, log_y: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bootstrap replicates refitted with the reference objective, one by one from the point estimate."""
    B = log_y.shape[0]
    theta = np.tile(np.asarray(theta0, float), (B, 1))
    ok = np.zeros(B, bool)
    for b in range(B):
        keep = weights[b] > 0
        if keep.sum() < 3:
            continue
        try:
            fit = fit_reference(est, x[keep], np.exp(log_y[b, keep]), weights[b, keep], [theta0])
        except (FitFailedError, ValueError, np.linalg.LinAlgError):  # counted as not converged
            continue
        theta[b], ok[b] = fit.theta, True
    return theta, ok
