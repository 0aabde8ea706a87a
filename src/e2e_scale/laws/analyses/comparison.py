"""Step 8, estimator comparison (appendix figure): every estimator fitted on the full ladder."""

from __future__ import annotations

from typing import Any

from e2e_scale.laws import estimators
from e2e_scale.laws.analyses.runner import Runner
from e2e_scale.laws.data import Curve


def compare(r: Runner, g: str, c: Curve, rows: list[dict], plots: dict) -> None:
    fits = {}
    for name in r.s.estimators:
        est = estimators.get(name)
        res, err = r.try_fit(est.name, c.hours, c.values, f"{g}/{c.scenario}")
        row: dict[str, Any] = {"group": g, "scenario": c.scenario, "estimator": est.name, "n_rungs": c.n}
        if res is None:
            row["status"] = f"failed: {err}"
            r.warn(f"comparison {g}/{c.scenario}: {err}")
        else:
            fits[est.name] = res
            row.update(res.params)
            d = res.diagnostics
            row.update(
                {
                    "rmsle": d.rmsle,
                    "mse": d.mse,
                    "status": "ok",
                    "converged": f"{d.n_converged}/{d.n_polished} of {d.n_starts} starts",
                }
            )
        rows.append(row)
    plots["comparison"][c.scenario] = (c, fits)
