"""The report's results: the scaling curves (Figure 1) and closed-loop MDBF against hours; the open-loop
tables (:mod:`e2e_scale.report.open_loop`) and the hardware section (:mod:`e2e_scale.report.hardware`)
are imported from here too."""

from __future__ import annotations

from typing import Any

import pandas as pd

from e2e_scale import study_figures
from e2e_scale.laws.data import METRIC_LABELS
from e2e_scale.report.closed_loop_curve import curve_section
from e2e_scale.report.fit import skipped
from e2e_scale.report.hardware import hardware_section, sizing_note, speed_choices
from e2e_scale.report.open_loop import diagnose_rises, open_loop_metrics, open_loop_section, tail_loss
from e2e_scale.report.writer import Writer, hours, mdbf_text, num, sample_runs
from e2e_scale.stages import registry
from e2e_scale.study import Study, fitted_law

__all__ = [
    "closed_loop_section",
    "diagnose_rises",
    "hardware_section",
    "open_loop_section",
    "scaling_section",
    "sizing_note",
    "speed_choices",
    "tail_loss",
]


def _laws(table2: pd.DataFrame) -> dict[tuple[str, str], tuple[str, Any]]:
    out = {}
    for _, row in table2.iterrows():
        out[(str(row["group"]), str(row["scenario"]))] = (
            str(row["estimator"]),
            lambda x, row=row: fitted_law(row, x),
        )
    return out


def scaling_section(w: Writer, s: Study, split: str) -> None:
    d = w.doc
    d.h(2, "4. Scaling curves per action type and backbone (Figure 1)")
    table2 = s.fit_tables().get("table2", pd.DataFrame())
    points = s.fit_points()
    metric = str(s.cfg.fit_laws.metric).lower()
    if not points.empty and "metric" in points:
        points = points[points["metric"] == metric]
    if "split" in points:
        points = points[points["split"] == split]
    laws = _laws(table2) if not table2.empty else {}
    unit = METRIC_LABELS.get(metric, metric.upper()) + (" [m]" if metric in ("fde", "ade") else "")
    rung_table = s.fit_tables().get("rungs", pd.DataFrame())
    path = study_figures.scaling_by_action(
        points, laws, w.fig_path("study-scaling_by_action.png"), unit, w.dpi, rung_table
    )
    level = float(s.cfg.fit_laws.bootstrap.level)
    w.own_figure(
        path,
        f"{unit} against training hours per action type and backbone, with the law fit-laws chose for each "
        f"(Table 2), extended ×4 beyond the largest rung; error bars: each rung's {level:.0%} interval "
        "(test samples and seeds resampled), points at the hours each rung holds",
    )
    if path is None:
        d.p("No fitted points.")
    fit = s.fit_laws
    done = fit is not None and fit.complete
    figs = [f for f in registry.reader_of(fit).figures() if f.name.startswith("model_size_")] if done else []
    for p in figs:
        w.copy_figure(
            fit, f"figures/{p.name}", f"Figure 1 (fit-laws): both backbones per action type, {p.stem}"
        )
    if not figs:
        why = "; ".join(t.removeprefix("**skipped** ") for t in skipped(s, "model_size"))
        d.p(f"No two-backbone figure: fit-laws skipped the model-size comparison ({why or 'one backbone'}).")


def closed_loop_section(w: Writer, s: Study, split: str, n_sample_runs: int) -> None:
    d = w.doc
    d.h(2, "6. Closed loop: MDBF against training hours")
    driven = s.driven()
    keyed = [r for r in s.runs if r.closed_loop is not None]
    todo = [r for r in keyed if not r.closed_loop.complete]
    if not driven:
        if todo:
            d.p(
                f"Closed-loop not run (0 of {len(keyed)} runs driven): build one with "
                f"`{todo[0].closed_loop.build_command}`, or every run with `{w.commands.pipeline}`."
            )
        else:
            d.p(f"Closed-loop not available for this config: {'; '.join(s.notes) or 'no run in the grid'}.")
        return
    mdbf = s.mdbf()
    c = s.cfg.closed_loop
    scenarios = c.sim.scenarios if "scenarios" in c.sim else c.scenarios  # a backend's own roads
    d.p(
        f"{len(driven)} of {len(keyed)} runs driven in `closed_loop/sim={c.sim.name}` "
        f"({', '.join(scenarios)}; "
        f"{c.instances} instance(s) of {c.length_km} km each at {c.rate_hz} Hz). A failure is the footprint "
        f"leaving the drivable area; MDBF = distance / failures with the {float(c.confidence):.0%} Poisson "
        "(Garwood) interval; a run without failure has only a lower bound."
    )
    table = pd.DataFrame(
        {
            "rung (h)": mdbf["hours"].map(hours),
            "backbone": mdbf["backbone"],
            "cameras": mdbf["cameras"],
            "seed": mdbf["seed"],
            "scenario": mdbf["scenario"],
            "distance [km]": mdbf["distance_km"].map(num),
            "failures": mdbf["failures"],
            "MDBF [km]": [mdbf_text(r) for _, r in mdbf.iterrows()],
            "oracle failures": mdbf["oracle_failures"],
        }
    )
    d.table(table)
    curve_section(w, mdbf)
    if todo:
        d.p(f"{len(todo)} run(s) not driven yet; the first: `{todo[0].closed_loop.build_command}`.")
    metrics, base = open_loop_metrics(s, split)
    fde = metrics[(metrics["metric"] == "fde") & (metrics["scenario"] == "all")]
    cv = base[(base["metric"] == "fde") & (base["scenario"] == "all")] if len(base) else None
    path = study_figures.closed_vs_open_loop(
        fde, mdbf[mdbf["scenario"] == "all"], w.fig_path("study-closed_vs_open_loop.png"), cv, w.dpi
    )
    w.own_figure(
        path,
        f"Closed-loop MDBF (all scenarios, Poisson interval; ▵ no failure: lower bound) beside open-loop FDE "
        f"({split} split) against training hours",
    )
    for r in sample_runs(driven, n_sample_runs):
        prefix = f"closed-loop-{r.closed_loop.name}"
        w.copy_figure(r.closed_loop, "failures.png", f"Failures of {r.label}: where it left the road", prefix)
        w.copy_figure(
            r.closed_loop, "rollout.gif", f"Rollout of {r.label}: front camera and predicted path", prefix
        )
