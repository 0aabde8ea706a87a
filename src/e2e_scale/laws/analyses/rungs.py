"""Step 0, the rungs fitted: every curve's value per rung with its interval, nominal and achieved hours.

The laws are fitted at the hours each rung really holds (``achieved_hours``, which make-splits records and
evaluate carries); the ladder names rungs by their nominal size. The interval of each value is the one the
fits' bootstrap resamples (evaluate's bootstrap over the test samples, and the seeds where there are
several), so a reader can see which rises of a curve are inside its noise. ``change_lo``/``change_hi`` is
the interval of the change from the previous rung, from the same replicates taken in pairs: evaluate draws
the same test blocks for every rung, so the common luck of the test set cancels in the difference.
"""

from __future__ import annotations

import numpy as np

from e2e_scale.laws.analyses.runner import Runner, group_label
from e2e_scale.laws.bootstrap import interval
from e2e_scale.laws.data import scenario_sort_key

METRIC_ORDER = ("fde", "ade", "mr")


def rungs(r: Runner, rows: list[dict]) -> None:
    def order(key: tuple) -> tuple:
        m, sc, b, k = key
        return (b, k, METRIC_ORDER.index(m) if m in METRIC_ORDER else 9, scenario_sort_key(sc))

    for key in sorted(r.curves, key=order):
        c = r.curves[key]
        source = r.interval_source(c)
        lo = c.value_lo if c.value_lo is not None else np.full(c.n, np.nan)
        hi = c.value_hi if c.value_hi is not None else np.full(c.n, np.nan)
        reps = r.rung_reps.get(key)
        spread = reps is not None and np.isfinite(lo).any()
        for j in range(c.n):
            prev = c.values[j - 1] if j else np.nan
            d_lo, d_hi = interval(reps[:, j] - reps[:, j - 1], r.level) if j and spread else (np.nan, np.nan)
            rows.append(
                {
                    "group": group_label(c.backbone, c.cameras),
                    "metric": c.metric,
                    "scenario": c.scenario,
                    "rung_hours": float(c.rungs[j]),
                    "achieved_hours": float(c.hours[j]),
                    "value": float(c.values[j]),
                    "lo": float(lo[j]),
                    "hi": float(hi[j]),
                    "seeds": int(np.isfinite(c.per_seed[:, j]).sum()),
                    # a rise over the previous rung that the interval of this value does not cover
                    "rise_outside_interval": bool(
                        j and c.values[j] > prev and np.isfinite(lo[j]) and lo[j] > prev
                    ),
                    "change": float(c.values[j] - prev) if j else np.nan,
                    "change_lo": float(d_lo),
                    "change_hi": float(d_hi),
                    "interval": source,
                }
            )
