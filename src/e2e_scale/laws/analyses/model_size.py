"""Step 7a, model size (§6.2.2): hours the larger backbone's law needs for the baseline's top-rung FDE."""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner
from e2e_scale.laws.data import scenario_sort_key


def model_size(r: Runner, fits: dict, rows: list[dict]) -> None:
    s = r.s
    base_b, large_b = s.baseline_backbone.lower(), s.larger_backbone.lower()
    pairs = sorted({k for (b, k, _sc) in fits if b == base_b} & {k for (b, k, _sc) in fits if b == large_b})
    if not pairs:
        have = sorted({b for (b, _k, _sc) in fits})
        r.skip(
            "model_size",
            "all",
            f"needs backbones '{base_b}' and '{large_b}' with the same cameras; the input has {have}",
        )
        return
    for k in pairs:
        for sc in sorted({sc for (b, kk, sc) in fits if kk == k}, key=scenario_sort_key):
            if (base_b, k, sc) not in fits or (large_b, k, sc) not in fits:
                r.skip("model_size", f"{k}cam/{sc}", f"scenario '{sc}' missing for one backbone")
                continue
            _r18, _b18, _n18, c18 = fits[(base_b, k, sc)]
            res, bf, norm, c50 = fits[(large_b, k, sc)]
            target, base_hours = float(c18.values[-1]), float(c18.hours[-1])
            hours = float(res.invert(target / norm))
            samples = (
                res.estimator.invert(bf.good, np.array([target / norm]))[:, 0] if bf is not None else None
            )
            where = f"model size {k}cam/{sc}"
            ci = r.hours_ci(samples, where)
            note = ""
            if np.isfinite(hours) and not c50.hours[0] <= hours <= c50.hours[-1]:
                note = f"outside {large_b}'s ladder ({c50.hours[0]:g}-{c50.hours[-1]:g} h): extrapolated"
            rows.append(
                {
                    "group": f"{large_b}-vs-{base_b}-{k}cam",
                    "scenario": sc,
                    "estimator": res.name,
                    "target_fde": target,
                    "baseline_hours": base_hours,
                    "larger_hours": hours,
                    "larger_lo": ci["lo"],
                    "larger_hi": ci["hi"],
                    "reduction_pct": 100.0 * (1.0 - hours / base_hours),
                    "reduction_lo": 100.0 * (1.0 - ci["hi"] / base_hours),
                    "reduction_hi": 100.0 * (1.0 - ci["lo"] / base_hours),
                    "unreachable_share": ci["unreachable_share"],
                    "note": note,
                }
            )
