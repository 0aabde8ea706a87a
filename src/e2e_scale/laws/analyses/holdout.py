"""Step 2, Table 1: the chosen law refitted on the first rungs predicts the hours of every later rung's FDE.

Rungs are the ladder's hours: the fit uses the first ``holdout_fit_rungs`` of them (the paper's 16-2048 h)
and must find each; a missing one is named, never replaced by the next size.
"""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner, fmt_rungs
from e2e_scale.laws.data import Curve


def holdout(r: Runner, g: str, c: Curve, chosen: str, rows: list[dict]) -> None:
    k = r.s.holdout_fit_rungs
    where = f"{g}/{c.scenario}"
    hours = r.rungs(0, k)
    if hours is None:
        r.skip(
            "table1",
            where,
            f"needs more than {k} rungs ({k} to fit, at least one to predict); {r.ladder_reason(k + 1)}",
        )
        return
    idx, missing = r.take(c, hours)
    if idx is None:
        r.skip(
            "table1", where, f"no point at {fmt_rungs(missing)}, one of the {k} rungs the law is fitted on"
        )
        return
    later = np.flatnonzero(c.rungs > hours[-1])
    if later.size == 0:
        r.skip("table1", where, f"needs more than {k} rungs ({k} to fit, at least one to predict), has {c.n}")
        return
    res, err = r.try_fit(chosen, c.hours[idx], c.values[idx], where)
    if res is None:
        r.skip("table1", where, f"{chosen} failed on the first {k} rungs: {err}")
        return
    bf = r.boot(res, c, f"table1/{where}", idx)
    for j in later:
        target, actual = float(c.values[j]), float(c.hours[j])
        pred = float(res.invert(target))
        samples = res.estimator.invert(bf.good, np.array([target]))[:, 0] if bf is not None else None
        ci = r.hours_ci(samples, f"Table 1 {where} target {target:.4g}")
        direction = (
            "unreachable" if not np.isfinite(pred) else "↓ optimistic" if pred < actual else "↑ pessimistic"
        )
        rows.append(
            {
                "group": g,
                "scenario": c.scenario,
                "estimator": chosen,
                "fit_rungs": k,
                "target": target,
                "actual_hours": actual,
                "pred_hours": pred,
                "pred_lo": ci["lo"],
                "pred_hi": ci["hi"],
                "direction": direction,
                "unreachable_share": ci["unreachable_share"],
            }
        )
