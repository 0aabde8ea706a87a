"""Step 1, estimator selection (§5.2, appendix D): fit on the first rungs, score on the next ones.

The rule is the paper's: the lowest validation MSE wins; Occam's razor (fewer parameters) decides only
between estimators that *tie* with it, i.e. whose validation MSE is within ``tie_tolerance`` (relative) of
the lowest: the paper's M2 over M4. An estimator whose MSE is clearly higher, such as the pure power law M1
the paper rejects, is never chosen for having fewer parameters. With ``selection=average`` the same scores
show beside the weights ``fit("average", ...)`` gives the same rungs (:mod:`e2e_scale.laws.averaging`),
and the later steps fit the average instead of one law.
"""

from __future__ import annotations

import numpy as np

from e2e_scale.laws import estimators
from e2e_scale.laws.analyses.runner import Runner, fmt_rungs
from e2e_scale.laws.averaging import choose
from e2e_scale.laws.data import Curve
from e2e_scale.laws.settings import selection_rungs

__all__ = ["choose", "rule_text", "select"]


def rule_text(tie_tolerance: float, selection: str = "select") -> str:
    """The selection rule in one sentence, for the report and the manifest summary."""
    if selection == "average":
        return (
            "the estimators averaged in log space (selection=average; M1 left out where M2 or M3, which "
            "contain it, are candidates), each weighted by e^(-n/2), e its mean squared log error over the "
            "n predictions of the last rungs from the rungs before them (Akaike-style; rolling origin), "
            "refitted on the rungs each step fits"
        )
    return (
        "lowest validation MSE of FDE wins; Occam's razor (fewest parameters) only between estimators "
        f"that tie with it (validation MSE within {tie_tolerance:.0%} of the lowest), as the paper "
        "prefers M2 over M4"
    )


def select(r: Runner, g: str, c: Curve, rows: list[dict]) -> str:
    s = r.s
    fb = estimators.get(s.fallback_estimator).name
    nf, nv = selection_rungs(s, r.ladder.size)
    where = f"{g}/{c.scenario}"
    hours = r.rungs(0, nf + nv)
    if hours is not None and nf < s.selection_fit_rungs:
        r.note(
            f"selection on a short ladder: fitted on its first {nf} rungs instead of "
            f"{s.selection_fit_rungs}, scored on the last {nv} (fit_laws.short_ladder=shrink)"
        )
    if hours is None:
        r.skip(
            "selection",
            where,
            f"needs {nf + nv} rungs ({nf} to fit, {nv} to score); "
            f"{r.ladder_reason(nf + nv)}; using the fallback estimator {fb}",
        )
        return fb
    idx, missing = r.take(c, hours)
    if idx is None:
        r.skip(
            "selection",
            where,
            f"needs {nf + nv} rungs ({nf} to fit, {nv} to score); no point at "
            f"{fmt_rungs(missing)} (not evaluated, or not in the input); using the "
            f"fallback estimator {fb}",
        )
        return fb
    x_fit, y_fit = c.hours[idx[:nf]], c.values[idx[:nf]]
    x_val, y_val = c.hours[idx[nf:]], c.values[idx[nf:]]
    scored = []
    for name in s.estimators:
        est = estimators.get(name)
        row = {
            "group": g,
            "scenario": c.scenario,
            "estimator": est.name,
            "n_params": est.n_params,
            "fit_hours": f"{x_fit[0]:g}-{x_fit[-1]:g}",
            "val_hours": f"{x_val[0]:g}-{x_val[-1]:g}",
            "mse_val": np.nan,
            "rmsle_val": np.nan,
            "rmsle_fit": np.nan,
            "chosen": False,
            "status": "ok",
        }
        res, err = r.try_fit(est.name, x_fit, y_fit, where)
        if res is None:
            row["status"] = f"failed: {err}"
            r.warn(f"selection {where}: {err}")
        else:
            pred = np.asarray(res.predict(x_val))
            row["mse_val"] = float(np.mean((pred - y_val) ** 2))
            row["rmsle_val"] = float(np.sqrt(np.mean(np.log(pred / y_val) ** 2)))
            row["rmsle_fit"] = res.diagnostics.rmsle
            if res.diagnostics.rising:
                row["status"] = "ok (curve rises with data)"
            scored.append(row)
        rows.append(row)
    if not scored:
        r.skip("selection", where, f"every estimator failed to converge; using the fallback {fb}")
        return fb
    if s.selection == "average":  # the weights fit("average") gives these rungs (the later steps refit it)
        avg, err = r.try_fit("average", c.hours[idx], c.values[idx], where)
        scores = [] if avg is None else avg.selection["scores"]
        weights = {x["estimator"]: x.get("weight", 0.0) for x in scores}
        for row in rows[-len(s.estimators) :]:
            row["weight"] = float(weights.get(row["estimator"], 0.0))
            row["chosen"] = row["weight"] > 0
        if avg is None:
            r.skip("selection", where, f"the average failed: {err}; using the fallback estimator {fb}")
            return fb
        return "average"
    pick = choose(scored, s.tie_tolerance)
    pick["chosen"] = True
    return str(pick["estimator"])
