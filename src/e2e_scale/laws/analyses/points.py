"""Step 6, number of points (appendix Table 4): M2 on the first k rungs, extrapolation RMSE on held-out rungs.

The loss is the paper's: the root mean squared error of FDE on the same held-out rungs for every k, those
after the largest k (the paper's 4096 and 8192 h, its Table 1 targets): the paper's parameters give exactly
its loss column, 0.2002 / 0.0244 / 0.0338 / 0.0179 for 5-8 points, at those two rungs. Scoring each k on
all the rungs after its own k (as this step did before) mixes in easier, nearer rungs for larger k.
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
    fits: list = []
    usable = [k for k in r.s.points_rungs if k < r.ladder.size]
    unusable = [k for k in r.s.points_rungs if k not in usable]
    if unusable:
        r.skip(
            "points",
            where if not usable else f"{where} k={','.join(map(str, unusable))}",
            f"k={unusable} leave no rung to score; {r.ladder_reason(min(unusable) + 1)}",
        )
    if not usable:
        plots["points"][c.scenario] = (c, fits)
        return
    held_out_after = float(r.ladder[max(usable) - 1])
    test = np.flatnonzero(c.rungs > held_out_after)
    if test.size == 0:
        r.skip("points", where, f"no point after {held_out_after:g} h to score the fits on")
        plots["points"][c.scenario] = (c, fits)
        return
    for k in usable:
        hours = r.ladder[:k]
        idx, missing = r.take(c, hours)
        if idx is None:
            r.skip("points", f"{where} k={k}", f"no point at {fmt_rungs(missing)}")
            continue
        res, err = r.try_fit(est, c.hours[idx], c.values[idx], where)
        if res is None:
            r.skip("points", f"{where} k={k}", f"{est} failed: {err}")
            continue
        x_test, y_test = c.hours[test], c.values[test]
        loss = float(rmse(res.predict(x_test), y_test))
        bf = r.boot(res, c, f"points/{where}/{k}", idx)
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
                "test_hours": "/".join(f"{h:g}" for h in x_test),
            }
        )
        fits.append((k, res))
    plots["points"][c.scenario] = (c, fits)
