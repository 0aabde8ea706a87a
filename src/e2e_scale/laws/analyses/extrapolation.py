"""Step 5, extrapolation beyond the data (§6.2.1): extra hours for 1/3/5 % lower FDE than at the top rung."""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner
from e2e_scale.laws.bootstrap import BootstrapFit
from e2e_scale.laws.data import Curve
from e2e_scale.laws.fitting import FitResult


def extrapolate(
    r: Runner, g: str, c: Curve, res: FitResult, bf: BootstrapFit | None, norm: float, rows: list[dict]
) -> None:
    where = f"{g}/{c.scenario}"
    x_max = float(c.hours[-1])
    observed = float(c.values[-1]) / norm
    fitted = r.s.extrapolation_base == "fitted"
    base = float(res.predict(x_max)) if fitted else observed
    base_b = None
    if bf is not None:
        base_b = (
            res.estimator.predict(bf.good, np.array([x_max]))[:, 0] if fitted else np.full(bf.n_ok, observed)
        )
    for pct in r.s.improvements_pct:
        target = base * (1.0 - pct / 100.0)
        extra = float(res.invert(target)) - x_max
        samples = None
        if bf is not None and base_b is not None:
            samples = res.estimator.invert(bf.good, (base_b * (1.0 - pct / 100.0))[:, None])[:, 0] - x_max
        ci = r.hours_ci(samples, f"extrapolation {where} {pct:g}%")
        rows.append(
            {
                "group": g,
                "scenario": c.scenario,
                "estimator": res.name,
                "improvement_pct": pct,
                "largest_hours": x_max,
                "base_fde": base * norm,
                "target_fde": target * norm,
                "extra_hours": extra,
                "lo": ci["lo"],
                "hi": ci["hi"],
                "unreachable_share": ci["unreachable_share"],
            }
        )
