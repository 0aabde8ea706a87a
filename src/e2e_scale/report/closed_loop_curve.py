"""The closed-loop MDBF curve read as the paper reads it (§6.3): every seed's drives of a rung pooled, each
step between rungs judged by the intervals (improvement, plateau, regression), and whether the best rung
separates from the smallest with no regression after it."""

from __future__ import annotations

import pandas as pd

from e2e_scale.report.writer import Writer, hours
from e2e_scale.sim.mdbf import pooled, read_curve


def pooled_mdbf(mdbf: pd.DataFrame, scenario: str = "all") -> pd.DataFrame:
    """One row per rung x backbone x camera set: the MDBF of all its seeds' drives of ``scenario`` pooled."""
    rows = []
    part = mdbf[mdbf["scenario"] == scenario]
    for (h, backbone, cameras), g in part.groupby(["hours", "backbone", "cameras"], sort=True):
        m = pooled(g["distance_km"].tolist(), g["failures"].tolist(), float(g["confidence"].iloc[0]))
        rows.append({"hours": h, "backbone": backbone, "cameras": cameras, "seeds": g["seed"].nunique(), **m})
    return pd.DataFrame(rows)


def curve_section(w: Writer, mdbf: pd.DataFrame) -> None:
    """A table of the pooled MDBF per rung with each step's verdict, and one line per ladder saying how the
    curve reads: the best rung, its separation from the smallest, any regression beyond the intervals."""
    pool = pooled_mdbf(mdbf)
    if pool.empty:
        return
    d = w.doc
    d.p(
        "Every seed's drives of a rung pooled (failures and kilometres summed, one Poisson interval). A step "
        "between neighbouring rungs is an *improvement* where the larger rung's interval lies wholly above "
        "the smaller's, a *regression* where wholly below, else a *plateau* (the intervals overlap)."
    )
    for (backbone, cameras), g in pool.groupby(["backbone", "cameras"], sort=True):
        g = g.sort_values("hours")
        read = read_curve([(float(r["hours"]), r.to_dict()) for _, r in g.iterrows()])
        verdicts = {after: v for _, after, v in read["steps"]}
        d.table(
            pd.DataFrame(
                {
                    "rung (h)": g["hours"].map(hours),
                    "seeds": g["seeds"],
                    "distance [km]": g["distance_km"].map(lambda x: f"{x:.2f}"),
                    "failures": g["failures"],
                    "pooled MDBF [km]": g["text"],
                    "step from the rung before": [verdicts.get(float(h), "") for h in g["hours"]],
                }
            )
        )
        sep = read["separation"]
        label = f"{backbone}, {int(cameras)} camera(s)"
        if sep is None:
            d.p(f"**{label}: no improvement over the smallest rung** (it is the best rung).")
            continue
        bound = ">= " if sep["ratio_is_lower_bound"] else ""
        after = (
            "no rung after it falls below it beyond the intervals"
            if not read["regressions"]
            else "regression beyond the intervals at "
            + ", ".join(f"{hours(h)} h" for h in read["regressions"])
        )
        d.p(
            f"**{label}: {'the curve holds' if read['holds'] else 'the curve does not hold'}.** Best rung "
            f"{hours(read['best_hours'])} h, {bound}{sep['ratio']:.2f}x the smallest rung's MDBF with "
            f"{'disjoint' if sep['disjoint'] else 'overlapping'} intervals (target: >= {sep['factor']:g}x, "
            f"disjoint); {after}."
        )
