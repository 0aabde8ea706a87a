"""Rules over the estimators M1-M4: the paper's selection (``select``) and model averaging (``average``).

Both rules score every candidate the same way: fitted on all points but the last ``val_points``, scored
on those (the paper's §5.2 split: fit 16-512 h, score 1024 and 2048 h). Then

- ``select`` keeps one estimator under the paper's rule (:func:`choose`: lowest validation MSE of y,
  fewest parameters among those that tie with it) and refits it on every point: a plain
  :class:`~e2e_scale.laws.fitting.FitResult` of that estimator;
- ``average`` refits every candidate on every point and combines their log predictions,
  ``ln y = sum_k w_k ln y_k(x)``, with Akaike-style weights from the validation errors
  (:func:`akaike_weights`): each candidate's validation log residuals read as Gaussian with the variance
  they show, so its predictive likelihood is ``msle_k ** (-n / 2)`` over its n validation predictions
  (a rolling origin: the first n - 2 points predict the last 2, the first n - 1 the last). A law nested in
  another candidate (M1, which M2 and M3 contain) is left out of the average (:data:`NESTED_IN`). The
  result is a ``FitResult`` whose estimator is an :class:`Ensemble`, with ``predict``, ``invert`` and
  ``floor`` as a single law's; its bootstrap (:func:`refit_ensemble_batch`) refits every candidate on
  each replicate, at every validation origin and on all points, so the weights are re-derived per
  replicate and the intervals carry the uncertainty of the choice between laws, not only of each law's
  parameters.

A log-space average's floor is the weighted geometric mean of its candidates' floors.
docs/laws-averaging.md gives the benchmark behind the rule.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from e2e_scale.laws import estimators, fitting, reference
from e2e_scale.laws.errors import FitFailedError, LawInputError
from e2e_scale.laws.estimators import Estimator
from e2e_scale.laws.fitting import refit_batch
from e2e_scale.laws.settings import SELECTION_RULES as RULES

#: points at the end of a curve that score the candidates (the paper validates on its 2 largest of 8)
VAL_POINTS = 2
#: the paper's tie margin of the selection (relative validation MSE) [fraction]
TIE_TOLERANCE = 0.01
#: bisection bracket of the ensemble's inversion, in ln hours (e^250 h is beyond any reachable target)
LN_X_RANGE = (-50.0, 250.0)
#: laws that are special cases of others: M1 is M2 at ε∞ = 0 and M3 at γ -> 0. The average leaves such a
#: law out when one that contains it is a candidate, so a floorless power law never pulls the average
#: off the floors the larger laws fit
NESTED_IN = {"M1": ("M2", "M3")}
#: validation mean squared log errors below this count as this: a perfect score on a noise-free curve
#: must not give one candidate infinite weight [ln units squared]
MSLE_FLOOR = 1e-12


def _finite(theta: np.ndarray) -> np.ndarray:
    """Theta with non-finite entries as 0: a component of weight 0 is computed, then masked out."""
    return np.where(np.isfinite(theta), theta, 0.0)


def choose(scored: list[dict[str, Any]], tie_tolerance: float) -> dict[str, Any]:
    """The chosen row of ``scored`` (rows with ``mse_val`` and ``n_params``) under the paper's rule."""
    best = min(float(r["mse_val"]) for r in scored)
    tied = [r for r in scored if float(r["mse_val"]) <= best * (1.0 + tie_tolerance) + 1e-15]
    return min(tied, key=lambda r: (r["n_params"], r["mse_val"]))


def akaike_weights(msle: np.ndarray, n_val: int) -> np.ndarray:
    """Weights (..., K) from validation mean squared log errors (..., K): ``msle ** (-n_val / 2)``,
    normalised over K; a non-finite error (a failed fit) weighs 0; rows with no finite error are NaN."""
    m = np.asarray(msle, float)
    finite = np.isfinite(m)
    ll = np.where(finite, -0.5 * n_val * np.log(np.maximum(m, MSLE_FLOOR)), -np.inf)
    top = np.max(ll, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore"):
        e = np.where(finite, np.exp(ll - top), 0.0)
        return e / e.sum(axis=-1, keepdims=True)


class Ensemble:
    """The weighted log-space average of several estimators, with an Estimator's batch interface.

    Its parameter vector packs the weights first, then every component's optimiser-space theta:
    ``[w_1 .. w_K, theta_1, .., theta_K]``; a component of weight 0 may carry NaN (it failed to fit).
    """

    name = "average"

    def __init__(self, components: Sequence[Estimator]) -> None:
        self.components = tuple(components)
        names = [e.name for e in self.components]
        self.formula = f"ln y = Σ w_k ln y_k(x), k in {', '.join(names)}"
        self.param_names = tuple(f"w_{n}" for n in names)
        self.sizes = [e.n_params for e in self.components]
        self.offsets = np.cumsum([len(names), *self.sizes])[:-1].tolist()

    def __repr__(self) -> str:
        return f"Ensemble({self.formula})"

    @property
    def n_params(self) -> int:
        return len(self.components) + sum(self.sizes)

    def pack(self, w: np.ndarray, thetas: Sequence[np.ndarray]) -> np.ndarray:
        """(B, P) from weights (B, K) and each component's (B, p_k)."""
        return np.concatenate([np.atleast_2d(w), *[np.atleast_2d(t) for t in thetas]], axis=1)

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        t = np.atleast_2d(np.asarray(theta, float))
        K = len(self.components)
        return t[:, :K], [t[:, o : o + p] for o, p in zip(self.offsets, self.sizes, strict=True)]

    def log_predict(self, theta: np.ndarray, log_x: np.ndarray, jac: bool = False) -> tuple[np.ndarray, None]:
        """``ln y_hat`` (B, n) for theta (B, P) and log_x (n,) or (B, n); no Jacobian."""
        w, thetas = self.unpack(theta)
        log_x = np.asarray(log_x, float)
        shape = (w.shape[0], log_x.shape[-1])
        out = np.zeros(shape)
        for k, (est, th) in enumerate(zip(self.components, thetas, strict=True)):
            use = w[:, k] > 0
            if not use.any():
                continue
            with np.errstate(all="ignore"):
                lp, _ = est.log_predict(_finite(th), log_x)
            out += np.where(use[:, None], w[:, k : k + 1] * lp, 0.0)
        return out, None

    def predict(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, float)
        logy, _ = self.log_predict(theta, np.log(np.atleast_1d(np.asarray(x, float))))
        return np.exp(logy[0]) if theta.ndim == 1 else np.exp(logy)

    def invert(self, theta: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Hours at which the average reaches y (bisection in ln x: every component falls with data);
        ``inf`` at or below the floor, 0 above the value at the smallest hours."""
        theta = np.asarray(theta, float)
        t2 = np.atleast_2d(theta)
        B = t2.shape[0]
        yb = np.atleast_1d(np.asarray(y, float))
        yb = np.broadcast_to(yb, (B, yb.shape[-1])) if yb.ndim == 1 else yb
        with np.errstate(divide="ignore", invalid="ignore"):
            ly = np.log(yb)
        lo = np.full(yb.shape, LN_X_RANGE[0])
        hi = np.full(yb.shape, LN_X_RANGE[1])
        at_lo = self.log_predict(t2, lo)[0]
        at_hi = self.log_predict(t2, hi)[0]
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            above = self.log_predict(t2, mid)[0] > ly  # not reached yet: the answer lies beyond mid
            lo = np.where(above, mid, lo)
            hi = np.where(above, hi, mid)
        x = np.exp(0.5 * (lo + hi))
        with np.errstate(divide="ignore"):
            floor = np.log(np.broadcast_to(np.atleast_1d(self.floor(t2))[:, None], yb.shape))
        x = np.where(at_lo <= ly, 0.0, x)
        x = np.where((at_hi > ly) | (ly <= floor) | ~np.isfinite(ly), np.inf, x)
        return x[0] if theta.ndim == 1 else x

    def floor(self, theta: np.ndarray) -> float | np.ndarray:
        """The weighted geometric mean of the components' floors (0 when a floorless one is weighted)."""
        theta = np.asarray(theta, float)
        w, thetas = self.unpack(theta)
        out = np.zeros(w.shape[0])
        for k, (est, th) in enumerate(zip(self.components, thetas, strict=True)):
            use = w[:, k] > 0
            with np.errstate(all="ignore"):
                lf = np.log(np.asarray(est.floor(_finite(th)), float))
                out += np.where(use, w[:, k] * lf, 0.0)
        f = np.exp(out)
        return float(f[0]) if theta.ndim == 1 else f

    def params(self, theta: np.ndarray) -> dict[str, float]:
        return {k: float(v[0]) for k, v in self.params_batch(theta).items()}

    def params_batch(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        w, _ = self.unpack(theta)
        return {n: w[:, k] for k, n in enumerate(self.param_names)}


def origins(n: int, val_points: int) -> list[int]:
    """Validation origins of a curve of ``n`` points: fit on the first ``o``, score on points ``o..n-1``,
    for o = n - val_points .. n - 1 (the paper's split is the first)."""
    return list(range(n - int(val_points), n))


def fit_rule(
    rule: str,
    x: Any,
    y: Any,
    *,
    candidates: Sequence[str] = estimators.ESTIMATORS,
    val_points: int = VAL_POINTS,
    tie_tolerance: float = TIE_TOLERANCE,
    objective: str = "log",
    weights: Any = None,
) -> Any:
    """``select`` or ``average`` over ``candidates`` on points (x hours, y metric): see the module.

    Every candidate is fitted on the first ``n - val_points`` points and scored on the rest: the MSE of y
    there is the paper's score (``select``). ``average`` also fits each on the first ``n - v`` points for
    every v below ``val_points`` (a rolling origin: the first n - 1 points predict the last), and weighs
    it by its squared log errors pooled over those origins. The result's ``selection`` holds each
    candidate's scores, the weights, the choice and (``fits``) the candidates refitted on every point.
    """
    t0 = time.perf_counter()
    if rule not in RULES:
        raise LawInputError(f"unknown rule {rule!r}: choose from {list(RULES)}")
    xs, ys, _counts, dups = fitting.clean_points(x, y)
    n = xs.size
    if val_points < 1 or n - val_points < fitting.MIN_POINTS:
        raise LawInputError(
            f"rule {rule!r} needs {fitting.MIN_POINTS} points to fit and {val_points} to score "
            f"({fitting.MIN_POINTS + val_points} distinct hours), got {n}"
        )
    w = None if weights is None else np.asarray(weights, float).ravel()
    comps = [estimators.get(c) for c in candidates]
    starts = origins(n, val_points) if rule == "average" else origins(n, val_points)[:1]
    rows: list[dict[str, Any]] = []
    val_theta: dict[str, list[np.ndarray]] = {}
    for est in comps:
        row: dict[str, Any] = {"estimator": est.name, "n_params": est.n_params, "mse_val": np.nan}
        row["msle_val"] = np.nan
        sq: list[float] = []
        thetas = []
        try:
            for o in starts:
                res = fitting.fit(
                    est, xs[:o], ys[:o], weights=None if w is None else w[:o], objective=objective
                )
                pred = np.asarray(res.predict(xs[o:]), float)
                if o == starts[0]:
                    row["mse_val"] = float(np.mean((pred - ys[o:]) ** 2))
                sq += list(np.log(pred / ys[o:]) ** 2)
                thetas.append(res.theta)
            row["msle_val"] = float(np.mean(sq))
            val_theta[est.name] = thetas
        except (FitFailedError, LawInputError) as err:
            row["mse_val"], row["status"] = np.nan, f"failed: {err}"
        rows.append(row)
    scored = [r for r in rows if np.isfinite(r["msle_val"])]
    if not scored:
        raise FitFailedError(f"rule {rule!r}: no candidate converged on the first {starts[0]} points")
    info: dict[str, Any] = {"rule": rule, "val_points": int(val_points), "scores": rows}
    if rule == "select":
        pick = choose(scored, tie_tolerance)
        info["chosen"] = pick["estimator"]
        res = fitting.fit(pick["estimator"], xs, ys, weights=w, objective=objective)
        res.selection = info
        return res
    n_err = sum(n - o for o in starts)
    names = [e.name for e in comps]
    for r in rows:
        inside = [m for m in NESTED_IN.get(r["estimator"], ()) if m in names]
        if inside:
            r["status"] = f"not averaged: a special case of {' and '.join(inside)}"
    msle = [np.inf if str(r.get("status", "")).startswith("not averaged") else r["msle_val"] for r in rows]
    wts = akaike_weights(np.array(msle), n_err)
    full: list[Any] = []
    for k, est in enumerate(comps):
        fitted = None
        if wts[k] > 0:
            try:
                fitted = fitting.fit(est, xs, ys, weights=w, objective=objective)
            except (FitFailedError, LawInputError) as err:
                rows[k]["status"] = f"failed on all points: {err}"
        full.append(fitted)
    wts = np.where([f is not None for f in full], wts, 0.0)
    if wts.sum() <= 0:
        raise FitFailedError(f"rule {rule!r}: no weighted candidate converged on all {n} points")
    wts = wts / wts.sum()
    for r, wk in zip(rows, wts, strict=True):
        r["weight"] = float(wk)
    ens = Ensemble(comps)
    packed = [
        f.theta if f is not None else np.full(e.n_params, np.nan) for f, e in zip(full, comps, strict=True)
    ]
    theta = ens.pack(wts[None], packed)[0]
    fitted_now = [f for f in full if f is not None]
    info.update(
        chosen="average",
        origins=starts,
        n_errors=n_err,
        fits={f.name: f for f in fitted_now},
        val_theta=val_theta,
        objective=objective,
    )
    yhat = ens.predict(theta, xs)
    diag = fitting._diagnostics(xs, ys, yhat, 0.5 * float(np.sum(np.log(yhat / ys) ** 2)), t0, dups)
    diag.n_starts = sum(f.diagnostics.n_starts for f in fitted_now)
    diag.n_polished = sum(f.diagnostics.n_polished for f in fitted_now)
    diag.n_converged = len(fitted_now)
    diag.failed_starts = [r["status"] for r in rows if str(r.get("status", "")).startswith("failed")]
    diag.at_bounds = [f"{f.name}.{b}" for f in fitted_now for b in f.diagnostics.at_bounds]
    diag.nfev = sum(f.diagnostics.nfev for f in fitted_now)
    return fitting.FitResult(ens, theta, xs, ys, diag, objective, selection=info)


def refit_ensemble_batch(point: Any, log_y: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bootstrap replicates (B, n) of an averaged fit: every weighted candidate refitted on each
    replicate at every validation origin (giving the replicate's weights) and on all points."""
    ens: Ensemble = point.estimator
    info = point.selection
    lx = np.log(point.x)
    B = log_y.shape[0]
    y_max = float(max(np.max(point.y), np.exp(log_y.max())))
    w0, thetas0 = ens.unpack(point.theta)
    msle = np.full((B, len(ens.components)), np.inf)
    full = []
    for k, est in enumerate(ens.components):
        full.append(np.full((B, est.n_params), np.nan))
        if w0[0, k] <= 0 or est.name not in info["val_theta"]:
            continue
        ref = info["objective"] == "reference" and est.name in reference.LHS_FORMS

        def refit(theta0: np.ndarray, upto: int, est: Estimator = est, ref: bool = ref):
            c = slice(0, upto)
            if ref:
                return reference.refit_reference_batch(est, theta0, point.x[c], log_y[:, c], weights[:, c])
            return refit_batch(est, theta0, lx[c], log_y[:, c], weights[:, c], y_max, max_iter=200, tol=1e-7)

        good = np.ones(B, bool)
        sq = np.zeros(B)
        for o, th0 in zip(info["origins"], info["val_theta"][est.name], strict=True):
            th, ok = refit(th0, o)
            with np.errstate(all="ignore"):
                sq += np.sum((est.log_predict(th, lx[o:])[0] - log_y[:, o:]) ** 2, axis=1)
            good &= ok
        th_f, ok_f = refit(thetas0[k][0], lx.size)
        good &= ok_f & np.isfinite(sq)
        msle[:, k] = np.where(good, sq / info["n_errors"], np.inf)
        full[k] = np.where(good[:, None], th_f, np.nan)
    wts = akaike_weights(msle, int(info["n_errors"]))
    ok = np.all(np.isfinite(wts), axis=1)
    return ens.pack(np.where(ok[:, None], wts, 0.0), full), ok
