"""Step 6, number of points (appendix Table 5): M2 on the first k rungs, extrapolation RMSE on the rest.

The loss is the paper's: the root mean squared error of FDE on the rungs after the k fitted ones (its
8-point row, 0.0179, is the RMSE of the paper's parameters at the 4096 and 8192 h targets).
"""

from __future__ import annotations

import numpy as np

from e2e_scale.laws import estimators
from e2e_scale.laws.analyses.runner import Runner, fmt_rungs
from e2e_scale.laws.bootstrap import interval
from e2e_scale.laws.data import Curve


def rmse(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Root mean squared error over the last axis (one value per replicate for a batch)."""
    return np.sqrt(np.mean((np.asarray(pred) - np.asarray(y)) ** 2, axis=-1))


def points(r: Runner, g: str, c: Curve, rows: list[dict], plots: dict) -> None:
    where = f"{g}/{c.scenario}"
    est = estimators.get(r.s.points_estimator).name
    fits = []
    for k in r.s.points_rungs:
        hours = r.rungs(0, k)
        if hours is None:
            r.skip("points", f"{where} k={k}", r.ladder_reason(k))
            continue
        idx, missing = r.take(c, hours)
        if idx is None:
            r.skip("points", f"{where} k={k}", f"no point at {fmt_rungs(missing)}")
            continue
        test = np.flatnonzero(c.hours > hours[-1])
        if test.size == 0:
            r.skip("points", f"{where} k={k}", f"{k} point(s) leave no rung to score with {c.n} rungs")
            continue
        res, err = r.try_fit(est, c.hours[idx], c.values[idx], where)
        if res is None:
            r.skip("points", f"{where} k={k}", f"{est} failed: {err}")
            continue
        x_test, y_test = c.hours[test], c.values[test]
        loss = float(rmse(res.predict(x_test), y_test))
        bf = r.boot(res, c.per_seed[:, idx], f"points/{where}/{k}")
        lo = hi = sd = np.nan
        if bf is not None and bf.n_ok:
            lb = rmse(res.estimator.predict(bf.good, x_test), y_test)
            lo, hi = interval(lb, r.level)
            sd = float(np.std(lb))
        rows.append(
            {
                "group": g,
                "scenario": c.scenario,
                "estimator": est,
                "n_points": k,
                **r.param_cols(res, bf),
                "extrapolation_rmse": loss,
                "rmse_sd": sd,
                "rmse_lo": lo,
                "rmse_hi": hi,
                "test_rungs": int(test.size),
            }
        )
        fits.append((k, res))
    plots["points"][c.scenario] = (c, fits)
