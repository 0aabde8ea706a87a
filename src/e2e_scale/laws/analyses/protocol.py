"""The protocol (§5.2) and every analysis of §6.2 and appendices C-E, in the paper's order, per group.

Per (backbone, cameras) group, on the primary metric (FDE): selection, Table 1, Table 2, extrapolation,
number of points and the estimator comparison per action type, then Table 3; model size and cameras across
groups. Each step lives in its own module; a step that lacks the rungs it needs is skipped with its reason.
"""

from __future__ import annotations

from typing import Any

import pandas as pd
from tqdm import tqdm

from e2e_scale.laws.analyses.cameras import camera_counts
from e2e_scale.laws.analyses.comparison import compare
from e2e_scale.laws.analyses.extrapolation import extrapolate
from e2e_scale.laws.analyses.holdout import holdout
from e2e_scale.laws.analyses.metrics import metrics
from e2e_scale.laws.analyses.model_size import model_size
from e2e_scale.laws.analyses.points import points
from e2e_scale.laws.analyses.rungs import rungs
from e2e_scale.laws.analyses.runner import Analysis, Runner, group_label, json_hours
from e2e_scale.laws.analyses.selection import rule_text, select
from e2e_scale.laws.analyses.table2 import all_rungs
from e2e_scale.laws.data import Curve
from e2e_scale.laws.errors import LawInputError
from e2e_scale.laws.settings import ProtocolSettings

TABLES = (
    "rungs",
    "selection",
    "table1",
    "table2",
    "table3",
    "extrapolation",
    "points",
    "comparison",
    "model_size",
    "cameras",
)


def _count_boot_tasks(r: Runner, groups: list[tuple[str, int]]) -> int:
    """Upper bound of the bootstrap fits, for the progress bar."""
    n = 0
    for b, k in groups:
        for c in r.scen_curves(b, k).values():
            n += 1 + (c.n > r.s.holdout_fit_rungs) + sum(kk < c.n for kk in r.s.points_rungs)
        sc = r.s.metrics_scenario
        n += sum((m, sc, b, k) in r.curves for m in r.s.metrics)
    return n


def _group_summary(r: Runner, g: str, curves: dict[str, Curve], chosen: dict, ext_rows: list[dict]) -> dict:
    return {
        "rungs": {sc: c.n for sc, c in curves.items()},
        "chosen_estimator": chosen,
        "extrapolation_extra_hours": {
            sc: {
                f"{row['improvement_pct']:g}%": {
                    "hours": json_hours(row["extra_hours"]),
                    "ci": [json_hours(row["lo"]), json_hours(row["hi"])],
                }
                for row in ext_rows
                if row["group"] == g and row["scenario"] == sc
            }
            for sc in curves
        },
    }


def run(r: Runner) -> Analysis:
    groups = r.groups()
    if not groups:
        raise LawInputError(
            f"no '{r.s.metric}' curve in the input (metrics present: {sorted({k[0] for k in r.curves})})"
        )
    if r.progress and r.s.bootstrap.replicates > 0:
        r.bar = tqdm(total=_count_boot_tasks(r, groups), desc="bootstrap fits", unit="fit")
    rows: dict[str, list[dict]] = {k: [] for k in TABLES}
    table2_fits: dict[tuple[str, int, str], tuple[Any, ...]] = {}
    summary_groups: dict[str, Any] = {}
    rungs(r, rows["rungs"])
    for backbone, cameras in groups:
        g = group_label(backbone, cameras)
        curves = r.scen_curves(backbone, cameras)
        plots: dict[str, Any] = {"scenarios": [], "metrics": [], "points": {}, "comparison": {}}
        chosen = {sc: select(r, g, c, rows["selection"]) for sc, c in curves.items()}
        for sc, c in curves.items():
            compare(r, g, c, rows["comparison"], plots)
            holdout(r, g, c, chosen[sc], rows["table1"])
            fitted = all_rungs(r, g, c, chosen[sc], rows["table2"], plots)
            if fitted is not None:
                table2_fits[(backbone, cameras, sc)] = (*fitted, c)
                extrapolate(r, g, c, *fitted, rows["extrapolation"])
            points(r, g, c, rows["points"], plots)
        metrics(r, backbone, cameras, rows["table3"], plots)
        r.out.plots[g] = plots
        summary_groups[g] = _group_summary(r, g, curves, chosen, rows["extrapolation"])
    model_size(r, table2_fits, rows["model_size"])
    camera_counts(r, rows["cameras"])
    if r.bar is not None:
        r.bar.close()
    for name, rs in rows.items():
        r.out.tables[name] = pd.DataFrame(rs)
    r.out.summary = {
        "groups": summary_groups,
        "selection_rule": rule_text(r.s.tie_tolerance, r.s.selection),
        "objective": r.s.objective,
        "ladder_hours": [float(h) for h in r.ladder],
        "model_size_reduction_pct": {
            f"{row['group']}/{row['scenario']}": {
                "pct": row["reduction_pct"],
                "ci": [row["reduction_lo"], row["reduction_hi"]],
            }
            for row in rows["model_size"]
        },
        "skipped_steps": len(r.out.skipped),
        "fitted_at": "achieved hours of each rung (nominal hours name the rungs)",
        "rises_outside_interval": [
            f"{row['group']}/{row['metric']}/{row['scenario']} at {row['rung_hours']:g} h"
            for row in rows["rungs"]
            if row["rise_outside_interval"]
        ],
        "bootstrap": {
            "replicates": r.s.bootstrap.replicates,
            "method": r.s.bootstrap.method,
            "level": r.level,
        },
    }
    return r.out


def run_protocol(
    curves: dict[tuple, Curve], settings: ProtocolSettings | None = None, progress: bool = True
) -> Analysis:
    """Every step of the protocol on ``curves`` (from :func:`e2e_scale.laws.data.build_curves`)."""
    return run(Runner(curves, settings or ProtocolSettings(), progress))
