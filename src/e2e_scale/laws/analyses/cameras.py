"""Step 7b, cameras (§6.2.3): FDE with one vs three cameras at one rung, seeds bootstrapped."""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner, group_label
from e2e_scale.laws.bootstrap import interval


def camera_counts(r: Runner, rows: list[dict]) -> None:
    s = r.s
    k1, k3 = s.cameras_compare
    rung = float(s.cameras_rung_hours)
    groups = r.groups()
    backbones = sorted({b for b, k in groups if (b, k1) in groups and (b, k3) in groups})
    if not backbones:
        r.skip(
            "cameras",
            "all",
            f"needs one backbone with both {k1} and {k3} cameras; groups are "
            f"{[group_label(*gg) for gg in groups]}",
        )
        return
    rng = np.random.default_rng([s.bootstrap.seed, 7])
    for b in backbones:
        c1s, c3s = r.scen_curves(b, k1), r.scen_curves(b, k3)
        for sc in [sc for sc in c1s if sc in c3s]:
            c1, c3 = c1s[sc], c3s[sc]
            if rung not in c1.rungs or rung not in c3.rungs:
                r.skip("cameras", f"{b}/{sc}", f"rung {rung:g} h missing for {k1} or {k3} cameras")
                continue
            v1 = c1.per_seed[:, int(np.flatnonzero(c1.rungs == rung)[0])]
            v3 = c3.per_seed[:, int(np.flatnonzero(c3.rungs == rung)[0])]
            v1, v3 = v1[np.isfinite(v1)], v3[np.isfinite(v3)]
            f1, f3 = float(v1.mean()), float(v3.mean())
            lo = hi = np.nan
            if max(v1.size, v3.size) > 1 and s.bootstrap.replicates > 0:
                B = s.bootstrap.replicates
                m1 = v1[rng.integers(0, v1.size, (B, v1.size))].mean(axis=1)
                m3 = v3[rng.integers(0, v3.size, (B, v3.size))].mean(axis=1)
                lo, hi = interval(100.0 * (m1 - m3) / m1, r.level)
            rows.append(
                {
                    "backbone": b,
                    "scenario": sc,
                    "rung_hours": rung,
                    f"fde_{k1}cam": f1,
                    f"fde_{k3}cam": f3,
                    "improvement_pct": 100.0 * (f1 - f3) / f1,
                    "lo": lo,
                    "hi": hi,
                    "seeds": f"{v1.size}/{v3.size}",
                }
            )
