"""The report's closed-loop diagnosis: why the models leave the road, from the closed-loop runs.

One table per study (a row per driven run: where its failures left the road, how much of the true path's
curvature its predicted path carries on the oracle's frames, its lateral error there), the lateral error
by curvature of the largest rung beside the oracle's, the oracle's controller sweep, and the largest and
smallest rung's diagnosis figure. Every figure comes from the closed-loop artifacts' ``diagnosis.json``.
"""

from __future__ import annotations

import pandas as pd

from e2e_scale.report.writer import Writer, hours, num
from e2e_scale.stages import registry
from e2e_scale.study import Study


def closed_loop_diagnosis_section(w: Writer, s: Study) -> None:
    """Section 6b: the diagnosis of every driven run that measured one (none: nothing is written)."""
    runs = [(r, registry.reader_of(r.closed_loop).diagnosis()) for r in s.driven()]
    runs = [(r, d) for r, d in runs if d]
    if not runs:
        return
    d = w.doc
    d.h(3, "6b. Closed-loop diagnosis: why the models leave the road")
    d.p(
        "Each failure is classified by the route's curvature where it happened: *outside* (the ego left "
        "the road away from the curve's centre: its path was too straight), *inside* (it cut the curve) or "
        "*straight* (|curvature| < 1/4 km). The model also predicts, open loop, on every few frames of the "
        "oracle's drive of the same scenarios: *curvature slope* is the least-squares slope of the "
        "predicted path's curvature on the true path's (1: it carries all of it, 0: straight paths), fitted "
        "as the circle through the ego tangent to its heading; *at look-ahead* fits only the points the "
        "pure-pursuit controller reaches. *Return gain* is the slope of the planned lateral position at "
        "3 s on the ego's offset from the lane centre (rendered 1 m left ... 1 m right): -1 plans back to "
        "the centre, 0 plans the same path whatever the offset (no lateral feedback)."
    )
    rows = []
    for r, diag in runs:
        sides = diag.get("failure_sides", {})
        cur = diag["curvature"]
        err = diag.get("shadow_errors_m", {})
        rows.append(
            {
                "rung (h)": hours(r.hours),
                "run": r.label,
                "failures out / in / straight": (
                    f"{sides.get('outside', 0)} / {sides.get('inside', 0)} / {sides.get('straight', 0)}"
                ),
                "curvature slope": num(cur["path"]["slope"], 2),
                "corr": num(cur["path"]["corr"], 2),
                "slope at look-ahead": num(cur["lookahead"]["slope"], 2),
                "lateral error 1 s [m]": num(err.get("lateral_err_1s_m"), 2),
                "lateral error 3 s [m]": num(err.get("lateral_err_3s_m"), 2),
                "return gain": num(diag.get("return_gain_3s"), 2),
            }
        )
    d.table(pd.DataFrame(rows))
    big, big_diag = max(runs, key=lambda rd: rd[0].hours)
    curves = pd.DataFrame(big_diag["curves"])
    if len(curves):
        d.p(
            f"Lateral offset from the lane centre by curvature while driving ({big.label} and the oracle); "
            "*towards inside* > 0 cuts the curve, < 0 drives too straight:"
        )
        d.table(
            pd.DataFrame(
                {
                    "policy": curves["policy"],
                    "curvature": curves["curvature"],
                    "samples": curves["samples"],
                    "towards inside [m]": curves["mean_inside_m"].map(lambda v: num(v, 2)),
                    "mean abs [m]": curves["mean_abs_m"].map(lambda v: num(v, 2)),
                    "p95 abs [m]": curves["p95_abs_m"].map(lambda v: num(v, 2)),
                }
            )
        )
    sweep = pd.DataFrame(big_diag.get("oracle_sweep", []))
    if len(sweep):
        d.p(
            "The controller's sensitivity: the oracle's lane-centre path tracked with each pure-pursuit "
            "look-ahead time at each cruise speed (95th percentile of |lateral offset| [m], failures):"
        )
        sweep["cell"] = [
            f"{num(p, 2)} ({int(f)})"
            for p, f in zip(sweep["p95_abs_offset_m"], sweep["failures"], strict=True)
        ]
        table = sweep.pivot(index="lookahead_s", columns="speed_factor", values="cell")
        table.columns = [f"speed x{c:g}" for c in table.columns]
        d.table(table.reset_index().rename(columns={"lookahead_s": "look-ahead [s]"}))
    small = min(runs, key=lambda rd: rd[0].hours)[0]
    for r in [small] if small is big else [small, big]:
        w.copy_figure(
            r.closed_loop,
            "diagnosis.png",
            f"Diagnosis of {r.label}: offset towards the inside by curvature, predicted against true "
            "curvature on the oracle's frames, the oracle's lateral error against look-ahead",
            f"closed-loop-{r.closed_loop.name}",
        )
