"""Step 4, Table 3: ADE, FDE and MR@2m each divided by its maximum and fitted with M2 (§6.2.1)."""

from __future__ import annotations

import numpy as np

from e2e_scale.laws import estimators
from e2e_scale.laws.analyses.runner import Runner, group_label


def metrics(r: Runner, backbone: str, cameras: int, rows: list[dict], plots: dict) -> None:
    g = group_label(backbone, cameras)
    sc = r.s.metrics_scenario
    est = estimators.get(r.s.metrics_estimator).name
    present = [m for m in r.s.metrics if (m, sc, backbone, cameras) in r.curves]
    if len(present) < 2:
        r.skip(
            "table3",
            g,
            f"needs at least two of the metrics {list(r.s.metrics)} for scenario '{sc}', has {present}",
        )
    for m in present:
        c = r.curves[(m, sc, backbone, cameras)]
        norm = float(np.max(c.values))
        res, err = r.try_fit(est, c.hours, c.values / norm, f"{g}/{sc}/{m}")
        if res is None:
            r.skip("table3", f"{g}/{m}", f"{est} failed: {err}")
            continue
        r.flag_rising(res, f"{g}/{sc}/{m}")
        bf = r.boot(res, c, f"table3/{g}/{m}", norm=norm)
        rows.append(
            {
                "group": g,
                "scenario": sc,
                "metric": m,
                "estimator": est,
                "n_rungs": c.n,
                "normaliser": norm,
                **r.param_cols(res, bf),
                "rmsle": res.diagnostics.rmsle,
            }
        )
        plots["metrics"].append((c, res, norm))
