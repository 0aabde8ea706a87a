"""Step 3, Table 2: the chosen estimators on all rungs of each action type's FDE divided by its maximum."""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner
from e2e_scale.laws.bootstrap import BootstrapFit
from e2e_scale.laws.data import Curve
from e2e_scale.laws.fitting import FitResult


def all_rungs(
    r: Runner, g: str, c: Curve, chosen: str, rows: list[dict], plots: dict
) -> tuple[FitResult, BootstrapFit | None, float] | None:
    where = f"{g}/{c.scenario}"
    norm = float(np.max(c.values))
    res, err = r.try_fit(chosen, c.hours, c.values / norm, where)
    if res is None:
        r.skip("table2", where, f"{chosen} failed on all rungs: {err}")
        return None
    r.flag_rising(res, where)
    bf = r.boot(res, c, f"table2/{where}", norm=norm)
    rows.append(
        {
            "group": g,
            "scenario": c.scenario,
            "estimator": chosen,
            "n_rungs": c.n,
            "normaliser": norm,
            **r.param_cols(res, bf),
            "rmsle": res.diagnostics.rmsle,
            "rising": res.diagnostics.rising,
        }
    )
    plots["scenarios"].append((c, res, norm))
    return res, bf, norm
