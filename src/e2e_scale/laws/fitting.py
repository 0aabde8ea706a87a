"""Fitting a scaling law: squared log residuals, a grid of starts, a vectorised damped Gauss-Newton, L-BFGS-B.

The default objective (``log``) is the sum of squared *log* residuals, ``sum w_i (ln y_hat_i - ln y_i)^2``:
the RMSLE the scaling-law literature scores extrapolation with, and scale-free, so a curve of FDE in metres
and one of miss rates in [0, 1] are fitted alike. ``fit`` runs every start of the estimator's grid through
:func:`refit_batch` (a damped Gauss-Newton / Levenberg-Marquardt iteration vectorised over starts, with box
bounds by projection), then refines the best distinct end points with ``scipy.optimize.minimize``
(L-BFGS-B, analytic gradient), keeps the best converged one and records the starts that failed.
``refit_batch`` is also the bootstrap's workhorse, warm-started from the point estimate.

``objective="reference"`` fits each law as the reference implementation of Alabdulmohsin et al. (NeurIPS
2022) does: the log residual of the law's left-hand side against ``ln(beta x^c)``, with eps_inf <= min y
and eps_0 >= max y (see :mod:`e2e_scale.laws.reference`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from e2e_scale.laws import estimators, reference
from e2e_scale.laws.errors import LawInputError, StartOutcomes
from e2e_scale.laws.estimators import Estimator

log = logging.getLogger(__name__)

MIN_POINTS = 3


@dataclass
class FitDiagnostics:
    """How a fit went: enough to judge it without re-running it."""

    n_points: int
    n_starts: int
    n_polished: int  # distinct best end points of the grid refined by L-BFGS-B
    n_converged: int
    failed_starts: list[str]
    cost: float  # 0.5 * sum of weighted squared log residuals
    rmsle: float  # root mean squared log error on the fitted points
    mse: float  # mean squared error on the fitted points, in the units of y
    at_bounds: list[str]  # optimiser-space parameters that ended on a bound
    rising: bool  # the points rise with data: a law that falls cannot describe them
    nfev: int
    seconds: float
    duplicates_averaged: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class FitResult:
    """A fitted law: ``.params``, ``.predict(x)``, ``.invert(y)`` and ``.diagnostics``."""

    estimator: Estimator
    theta: np.ndarray
    x: np.ndarray
    y: np.ndarray
    diagnostics: FitDiagnostics
    objective: str = "log"
    #: a rule's record (``fit("select" | "average", ...)``): each candidate's validation scores, the
    #: weights and the choice; None for a single estimator's fit
    selection: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return self.estimator.name

    @property
    def params(self) -> dict[str, float]:
        """Natural parameters, e.g. ``{"beta": 1.95, "c": -0.35, "eps_inf": 0.81}`` for M2."""
        return self.estimator.params(self.theta)

    @property
    def floor(self) -> float:
        """The law's value with infinite data (eps_inf for M2/M4, beta gamma^c for M3, 0 for M1)."""
        return float(self.estimator.floor(self.theta))

    def predict(self, x: Any) -> np.ndarray | float:
        """y at hours x (scalar in, scalar out)."""
        out = self.estimator.predict(self.theta, np.atleast_1d(np.asarray(x, float)))
        return float(out[0]) if np.ndim(x) == 0 else out

    def invert(self, y: Any) -> np.ndarray | float:
        """Hours needed to reach y; ``math.inf`` where y is at or below the floor: unreachable, not a number.

        Use :meth:`reachable` to tell the two apart without comparing with infinity.
        """
        out = self.estimator.invert(self.theta, np.atleast_1d(np.asarray(y, float)))
        return float(out[0]) if np.ndim(y) == 0 else out

    def reachable(self, y: Any) -> np.ndarray | bool:
        out = np.isfinite(np.atleast_1d(self.invert(y)))
        return bool(out[0]) if np.ndim(y) == 0 else out

    def __repr__(self) -> str:
        ps = ", ".join(f"{k}={v:.4g}" for k, v in self.params.items())
        d = self.diagnostics
        return (
            f"FitResult({self.name}: {self.estimator.formula}; {ps}; rmsle={d.rmsle:.3g}, "
            f"{d.n_converged}/{d.n_polished} polished of {d.n_starts} starts converged)"
        )


def clean_points(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Sorted, de-duplicated points and their multiplicities; one clear error for points a law can't use.

    Duplicate hours are averaged (the caller warns, naming them); their count becomes the point's weight
    only when the caller asks for it, so by default every distinct rung counts once.
    """
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    if x.shape != y.shape:
        raise LawInputError(f"x and y differ in length ({x.size} vs {y.size})")
    bad = ~np.isfinite(x) | ~np.isfinite(y)
    if bad.any():
        idx = np.flatnonzero(bad)[:5].tolist()
        raise LawInputError(f"{int(bad.sum())} point(s) with NaN or infinite values at index {idx}")
    nonpos = (x <= 0) | (y <= 0)
    if nonpos.any():
        idx = np.flatnonzero(nonpos)[:5].tolist()
        raise LawInputError(
            f"{int(nonpos.sum())} point(s) with hours or value <= 0 at index {idx}: laws are fitted on logs"
        )
    ux, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    uy = np.bincount(inv, weights=y) / counts
    dups = ux[counts > 1].tolist()
    if ux.size < MIN_POINTS:
        raise LawInputError(f"{ux.size} distinct point(s): a scaling law needs at least {MIN_POINTS}")
    return ux, uy, counts.astype(float), dups


def is_rising(x: np.ndarray, y: np.ndarray) -> bool:
    """True when the log-log trend goes up with data (slope of ln y on ln x above zero)."""
    lx, ly = np.log(x), np.log(y)
    return bool(np.polyfit(lx, ly, 1)[0] > 0)


def fit(
    estimator: str | Estimator,
    x: Any,
    y: Any,
    *,
    weights: Any = None,
    starts: Sequence[np.ndarray] | None = None,
    polish: int = 5,
    max_iter: int = 1000,
    lm_iter: int = 300,
    objective: str = "log",
) -> FitResult:
    """Fit one scaling law (``"M1"`` .. ``"M4"``) to points (x hours, y metric); the rules over the laws
    (``select``, ``average``) go through :func:`e2e_scale.laws.api.fit`, the public entry point.

    >>> from e2e_scale.laws import fit
    >>> law = fit("M2", [16, 32, 64, 128, 256, 512], [1.5, 1.3, 1.15, 1.05, 0.98, 0.93])
    >>> law.params, law.predict(4096), law.invert(0.9)  # doctest: +SKIP

    Duplicate hours are averaged; points must be finite and positive; at least 3 distinct hours. Every
    start of the estimator's grid (or ``starts``, optimiser-space vectors) is run through a vectorised
    damped Gauss-Newton; the ``polish`` best distinct end points are then refined with
    ``scipy.optimize.minimize(method="L-BFGS-B")`` within the bounds. The best converged fit is kept and
    the failed starts are listed in ``.diagnostics.failed_starts``. Raises
    :class:`FitFailedError` when no start converges. ``objective="reference"``: see the module docstring.
    """
    est = estimator if isinstance(estimator, Estimator) else estimators.get(estimator)
    t0 = time.perf_counter()
    xs, ys, _counts, dups = clean_points(x, y)
    w = np.ones_like(xs) if weights is None else np.asarray(weights, float).ravel()
    if w.shape != xs.shape:
        raise LawInputError("weights must have one entry per distinct hours value")
    if objective not in ("log", "reference"):
        raise LawInputError(f"objective={objective!r}: choose log or reference")
    if objective == "reference" and est.name in reference.LHS_FORMS:
        ref = reference.fit_reference(est, xs, ys, w, starts)
        diag = _diagnostics(xs, ys, est.predict(ref.theta, xs), ref.cost, t0, dups)
        diag.n_starts, diag.n_polished, diag.n_converged = ref.n_starts, ref.n_starts, ref.n_converged
        diag.failed_starts, diag.at_bounds, diag.nfev = ref.failed, ref.at_bounds, ref.nfev
        return FitResult(est, ref.theta, xs, ys, diag, "reference")
    lx, ly, sw = np.log(xs), np.log(ys), np.sqrt(w)
    lo, hi = est.bounds(float(ys.max()))
    grid = list(starts) if starts is not None else est.starts(xs, ys)

    # Stage 1: every start of the grid at once through the vectorised damped Gauss-Newton, which walks the
    # flat valleys of M4 far faster than a start-by-start optimiser. Stage 2: scipy's bounded quasi-Newton
    # (L-BFGS-B, analytic gradient) from the best ``polish`` distinct end points; it certifies convergence
    # (its status) and lands exactly on active bounds, where the optima of degenerate M4 fits lie.
    S = np.clip(np.array([np.asarray(s, float) for s in grid]), lo, hi)
    pre, _ = refit_batch(
        est,
        S,
        lx,
        np.tile(ly, (len(S), 1)),
        np.tile(w, (len(S), 1)),
        float(ys.max()),
        max_iter=lm_iter,
        tol=1e-10,
    )
    pre = np.where(np.isfinite(pre), pre, S)
    with np.errstate(all="ignore"):
        pre_cost = 0.5 * np.sum(w * (est.log_predict(pre, lx)[0] - ly) ** 2, axis=1)
    outcomes = StartOutcomes()
    for i in np.flatnonzero(~np.isfinite(pre_cost)):
        outcomes.fail(int(i), "non-finite cost")
    order = [
        int(i)
        for i in np.argsort(np.where(np.isfinite(pre_cost), pre_cost, np.inf))
        if np.isfinite(pre_cost[i])
    ]
    chosen: list[int] = []
    for i in order:
        if not any(np.allclose(pre[i], pre[j], rtol=1e-6, atol=1e-9) for j in chosen):
            chosen.append(i)
        if len(chosen) == polish:
            break

    def fun_grad(theta: np.ndarray) -> tuple[float, np.ndarray]:
        logy, J = est.log_predict(theta, lx, jac=True)
        r = sw * (logy[0] - ly)
        return 0.5 * float(r @ r), (sw[:, None] * J[0]).T @ r

    nfev = 0
    for i in chosen:
        try:
            with np.errstate(all="ignore"):
                res = minimize(
                    fun_grad,
                    pre[i],
                    jac=True,
                    method="L-BFGS-B",
                    bounds=list(zip(lo, hi, strict=True)),
                    options={"maxiter": max_iter, "ftol": 1e-13, "gtol": 1e-9},
                )
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as err:
            outcomes.fail(i, f"{type(err).__name__}: {err}")
            continue
        nfev += int(res.nfev)
        if not np.isfinite(res.fun) or not np.all(np.isfinite(res.x)):
            outcomes.fail(i, "non-finite result")
            continue
        # L-BFGS-B reports ABNORMAL when its line search cannot improve a point that is already optimal to
        # machine precision; the projected gradient tells that case from a real failure.
        _, grad = fun_grad(res.x)
        pushing = ((res.x <= lo) & (grad > 0)) | ((res.x >= hi) & (grad < 0))
        pgrad = float(np.max(np.abs(np.where(pushing, 0.0, grad))))
        if not (res.success or pgrad <= 1e-6 * max(1.0, abs(res.fun))):
            outcomes.fail(i, str(res.message).strip() or "did not converge")
            continue
        outcomes.converged(res, res.fun)
    best = outcomes.best_or_raise(est.name, len(grid))
    theta = best.x
    cost = float(best.fun)
    yhat = est.predict(theta, xs)
    names = list(est.theta_names)
    tol = 1e-6 * np.maximum(hi - lo, 1e-12)
    at_bounds = [
        n for n, t, a, b, tl in zip(names, theta, lo, hi, tol, strict=True) if t - a <= tl or b - t <= tl
    ]
    diag = _diagnostics(xs, ys, yhat, cost, t0, dups)
    diag.n_starts, diag.n_polished, diag.n_converged = len(grid), len(chosen), outcomes.n_ok
    diag.failed_starts, diag.at_bounds, diag.nfev = outcomes.failed, at_bounds, nfev
    return FitResult(est, theta, xs, ys, diag, objective)


def _diagnostics(
    xs: np.ndarray, ys: np.ndarray, yhat: np.ndarray, cost: float, t0: float, dups: list[float]
) -> FitDiagnostics:
    """The data-side diagnostics of a fit (the optimiser's counts are filled in by the caller)."""
    return FitDiagnostics(
        n_points=int(xs.size),
        n_starts=0,
        n_polished=0,
        n_converged=0,
        failed_starts=[],
        cost=cost,
        rmsle=float(np.sqrt(np.mean((np.log(yhat) - np.log(ys)) ** 2))),
        mse=float(np.mean((yhat - ys) ** 2)),
        at_bounds=[],
        rising=is_rising(xs, ys),
        nfev=0,
        seconds=time.perf_counter() - t0,
        duplicates_averaged=[float(d) for d in dups],
    )


def refit_batch(
    est: Estimator,
    theta0: np.ndarray,
    log_x: np.ndarray,
    log_y: np.ndarray,
    weights: np.ndarray,
    y_max: float,
    max_iter: int = 200,
    tol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:
    """Refit many replicates at once: projected Levenberg-Marquardt on the weighted log residuals.

    ``theta0`` (p,) or (B, p) warm start; ``log_x`` (n,) or (B, n); ``log_y`` and ``weights`` (B, n).
    Returns theta (B, p) and a converged mask (B,). A step is accepted per replicate only when it lowers
    that replicate's cost, so no replicate ends worse than its warm start; bounds are enforced by
    projecting each step onto the box.
    """
    B = log_y.shape[0]
    theta = np.broadcast_to(np.asarray(theta0, float), (B, est.n_params)).copy()
    lo, hi = est.bounds(y_max)
    theta = np.clip(theta, lo, hi)
    sw = np.sqrt(weights)
    lam = np.full(B, 1e-3)
    eye = np.eye(est.n_params)
    active = np.ones(B, bool)
    converged = np.zeros(B, bool)
    checkpoint = None

    def cost_of(th: np.ndarray, rows: np.ndarray) -> np.ndarray:
        lxr = log_x if log_x.ndim == 1 else log_x[rows]
        logy, _ = est.log_predict(th, lxr)
        r = sw[rows] * (logy - log_y[rows])
        return np.sum(r * r, axis=1)

    with np.errstate(all="ignore"):
        cost = cost_of(theta, np.arange(B))
        for it in range(max_iter):
            if it % 25 == 0:
                # stalled in a flat valley (M4's degenerate directions): the cost, which is what the
                # predictions depend on, no longer moves, so the replicate counts as converged
                if checkpoint is not None:
                    stalled = active & (checkpoint - cost <= 1e-6 * (1e-12 + checkpoint))
                    converged[stalled] = np.isfinite(cost[stalled])
                    active &= ~stalled
                checkpoint = cost.copy()
            rows = np.flatnonzero(active)
            if rows.size == 0:
                break
            lxr = log_x if log_x.ndim == 1 else log_x[rows]
            logy, J = est.log_predict(theta[rows], lxr, jac=True)
            r = sw[rows] * (logy - log_y[rows])
            Jw = J * sw[rows][..., None]
            g = np.einsum("bnp,bn->bp", Jw, r)
            H = np.einsum("bnp,bnq->bpq", Jw, Jw)
            diag = np.einsum("bpp->bp", H)
            A = H + (lam[rows][:, None] * np.maximum(diag, 1e-12))[:, :, None] * eye + 1e-12 * eye
            try:
                step = -np.linalg.solve(A, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = -g / np.maximum(np.einsum("bpp->bp", A), 1e-12)
            cand = np.clip(theta[rows] + step, lo, hi)
            new_cost = cost_of(cand, rows)
            better = np.isfinite(new_cost) & (new_cost < cost[rows])
            gain = np.where(better, cost[rows] - new_cost, 0.0)
            theta[rows[better]] = cand[better]
            lam[rows] = np.where(better, np.maximum(lam[rows] / 3.0, 1e-9), lam[rows] * 4.0)
            old = cost[rows].copy()
            cost[rows[better]] = new_cost[better]
            moved = np.max(np.abs(step), axis=1)
            done = (better & (gain <= tol * (1e-12 + old))) | (moved <= 1e-10) | (lam[rows] > 1e10)
            converged[rows[done]] = np.isfinite(cost[rows[done]])
            active[rows[done]] = False
    return theta, converged & np.all(np.isfinite(theta), axis=1)
