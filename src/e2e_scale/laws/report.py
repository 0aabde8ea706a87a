"""Write an :class:`~e2e_scale.laws.analyses.Analysis` to disk: tables, figures and ``report.md``."""

from __future__ import annotations

import logging
from functools import partial
from pathlib import Path
from typing import Any

from e2e_scale.laws import figures, tables
from e2e_scale.laws.analyses import Analysis, ProtocolSettings, group_label, rule_text

log = logging.getLogger(__name__)

OBJECTIVE_TEXT = {
    "log": "Fits minimise the sum of squared log residuals of the metric (RMSLE) from a grid of starts; "
    "positive parameters are fitted through their logs, within bounds (`fit_laws.objective=log`).",
    "reference": "Fits minimise the reference objective of Alabdulmohsin et al. (NeurIPS 2022): the squared "
    "log residual of each law's left-hand side (y − ε∞ for M2, (y − ε∞)/(ε0 − y)^α for M4, y for M1 and "
    "M3) against β x^c, with ε∞ ≤ min y and ε0 ≥ max y (`fit_laws.objective=reference`).",
}

SECTIONS = (
    ("rungs", "0. The rungs fitted: each value with its interval, at the hours the rung holds"),
    (
        "selection",
        "1. Estimator selection (fit on the first rungs, score on the next; paper §5.2, appendix D)",
    ),
    ("table1", "2. Table 1: hours predicted to reach the FDE of later rungs (↓ optimistic, ↑ pessimistic)"),
    ("table2", "3. Table 2: chosen estimators on all rungs, FDE per action type divided by its maximum"),
    ("table3", "4. Table 3: ADE, FDE and MR@2m divided by their maximum, fitted with M2"),
    ("extrapolation", "5. Extrapolation beyond the data: extra hours for an FDE improvement"),
    (
        "points",
        "6. Number of points (appendix Table 4): M2 on the first k rungs, RMSE on the rest",
    ),
    (
        "model_size",
        "7a. Model size: hours the larger backbone needs for the baseline's FDE at its largest rung",
    ),
    ("cameras", "7b. Cameras: FDE with one vs three cameras at one rung"),
    ("comparison", "8. Estimator comparison: all four on the full ladder (appendix figure)"),
)


def _figures(analysis: Analysis, settings: ProtocolSettings, folder: Path) -> dict[str, list[Path]]:
    made: dict[str, list[Path]] = {k: [] for k in ("table2", "table3", "points", "comparison", "model_size")}
    for g, plots in analysis.plots.items():
        for key, fn, data in (
            ("table2", partial(figures.normalised, "scenarios"), plots["scenarios"]),
            ("table3", partial(figures.normalised, "metrics"), plots["metrics"]),
            ("points", figures.points, plots["points"]),
            ("comparison", figures.estimators, plots["comparison"]),
        ):
            path = fn(data, g, folder / f"{key}_{g}.png")
            if path is not None:
                made[key].append(path)
    base, large = settings.baseline_backbone.lower(), settings.larger_backbone.lower()
    for cams in sorted({int(g.rsplit("-", 1)[1].removesuffix("cam")) for g in analysis.plots}):
        gb, gl = group_label(base, cams), group_label(large, cams)
        if gb in analysis.plots and gl in analysis.plots:
            by_sc: dict[str, list] = {}
            for g in (gb, gl):
                for curve, res, norm in analysis.plots[g]["scenarios"]:
                    by_sc.setdefault(curve.scenario, []).append((g, curve, res, norm))
            pairs = [(sc, e) for sc, e in by_sc.items() if len(e) == 2]
            path = figures.model_size(pairs, folder / f"model_size_{cams}cam.png")
            if path is not None:
                made["model_size"].append(path)
    return made


def write_report(analysis: Analysis, settings: ProtocolSettings, out: Path, meta: dict[str, Any]) -> str:
    """Tables under ``out/tables``, figures under ``out/figures``, and ``out/report.md``; returns it."""
    md_tables = {
        name: tables.write(name, analysis.tables.get(name), out / "tables")
        for name, _ in SECTIONS
        if name in analysis.tables
    }
    figs = _figures(analysis, settings, out / "figures")
    b = settings.bootstrap
    lines = [
        "# Scaling laws: fit-laws report",
        "",
        f"Input: `{meta.get('input', '?')}` ({meta.get('rows', '?')} rows, {meta.get('curves', '?')} "
        f"curves). Primary metric: {settings.metric.upper()}.",
        "",
        OBJECTIVE_TEXT[settings.objective]
        + " Intervals: "
        + (
            f"{b.level:.0%} percentile bootstrap, {b.replicates} replicates, {b.method} resampling of the "
            "fitting points, refitted from the point estimate; each replicate first draws every rung's "
            "value from evaluate's own bootstrap of it over the test samples (replicate b of every rung "
            "resamples the same blocks of the same test sessions, so the rungs stay paired) and resamples "
            "the seeds where a curve has several, so the values are not treated as exact (a curve from a "
            "CSV without replicates is: its interval column says so)."
            if b.replicates > 0
            else "none (bootstrap replicates = 0)."
        ),
        f" Extrapolation improvements are relative to the {settings.extrapolation_base} FDE at the "
        "largest rung.",
        "",
        "Every law is fitted at the hours each rung really holds (`achieved_hours`, recorded by "
        "make-splits; a cluster-grown rung can miss its nominal size), not at the nominal size that names "
        "the rung; the rungs table shows both.",
        "",
        f"Selection rule: {rule_text(settings.tie_tolerance, settings.selection)}. Rungs are taken by "
        "their hours "
        f"({', '.join(f'{h:g}' for h in analysis.summary.get('ladder_hours', []))} h), never by position.",
        "",
    ]
    if analysis.warnings:
        lines += ["## Warnings", "", *(f"- {w}" for w in analysis.warnings), ""]
    lines += ["## Skipped steps", ""]
    lines += [f"- **{s['step']}** ({s['where']}): {s['reason']}" for s in analysis.skipped] or [
        "- none: every step had the rungs it needs"
    ]
    lines.append("")
    rises = analysis.summary.get("rises_outside_interval", [])
    if rises:
        lines += [
            "## Rises outside the interval",
            "",
            "The metric rises from one rung to the next by more than the larger rung's interval reaches: "
            "noise in the test samples does not explain it (optimisation or data may).",
            "",
            *(f"- {x}" for x in rises),
            "",
        ]
    if analysis.notes:
        lines += ["## Interval notes", "", *(f"- {n}" for n in analysis.notes), ""]
    for name, title in SECTIONS:
        if name not in md_tables:
            continue
        lines += [f"## {title}", "", md_tables[name]]
        for p in figs.get(name, []):
            lines += [f"![{p.stem}](figures/{p.name})", ""]
    text = "\n".join(lines)
    (out / "report.md").write_text(text)
    log.info("report: %s", out / "report.md")
    return text
