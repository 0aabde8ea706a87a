"""`e2e-scale fit-laws`: the scaling laws M1-M4 and every analysis of the paper, on a table of metrics.

Input: ``fit_laws.input=<csv>`` (short form ``input=<csv>``) with columns ``hours``, ``value`` and any of
``metric``, ``scenario``, ``backbone``, ``cameras``, ``seed``. Output: ``report.md`` with every table,
the skipped protocol steps and why, ``tables/*.csv|md``, ``figures/*.png`` and a manifest summary with
the headline numbers (chosen estimator per scenario, hours for each FDE improvement with intervals).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.laws.analyses import ProtocolSettings, run_protocol
from e2e_scale.laws.data import SCENARIO_ORDER, build_curves, read_points
from e2e_scale.laws.report import write_report
from e2e_scale.stages._runner import run_stage, task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import evaluation_grid
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)


def settings_from(cfg: DictConfig) -> ProtocolSettings:
    """The pure protocol settings from the ``fit_laws`` section (its keys are ProtocolSettings' own).

    Fitting the study's own runs, the rungs are the composed ladder's sizes unless ``fit_laws.ladder_hours``
    names them; with ``input=`` they are the CSV's hours unless it does.
    """
    from dataclasses import replace

    from e2e_scale.config import to_container
    from e2e_scale.geo.ladder import ladder_sizes

    settings = ProtocolSettings.from_mapping(to_container(cfg.fit_laws))
    if settings.ladder_hours is None and not cfg.fit_laws.input:
        sizes = ladder_sizes(float(cfg.ladder.min_hours), float(cfg.ladder.max_hours))
        settings = replace(settings, ladder_hours=tuple(float(h) for h in sizes))
    try:
        settings.check()
    except UserError as err:
        raise UserError(f"fit_laws: {err}") from None
    return settings


def collect_evaluations(cfg: DictConfig, path: Path) -> Path:
    """Concatenate the metrics.csv of every finished evaluate run of the grid into ``path``; list the rest."""
    grid = evaluation_grid(cfg, task_overrides())
    done = [a for a in grid if a.complete]
    for missing in (a for a in grid if not a.complete):
        log.warning(
            "not fitted, evaluate run missing: %s (build it with: %s)", missing.name, missing.build_command
        )
    if not done:
        raise UserError(
            "no finished evaluate artifact for this config's ladder; train and evaluate the rungs first"
        )
    metrics = pd.concat([pd.read_csv(a.path / "metrics.csv") for a in done], ignore_index=True)
    metrics = metrics[(metrics["split"] == cfg.fit_laws.split) & metrics["scenario"].isin(SCENARIO_ORDER)]
    metrics.to_csv(path, index=False)
    log.info("fitting the metrics of %d of %d evaluate runs", len(done), len(grid))
    return path


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    settings = settings_from(cfg)
    if cfg.fit_laws.input:
        path = Path(cfg.fit_laws.input).resolve()
    else:  # the finished evaluate artifacts of this config's grid, in fit-laws' long format
        path = collect_evaluations(cfg, out / "points.csv")
    points = read_points(path)
    dropped: list[dict[str, str]] = []
    curves, warnings = build_curves(points, dropped)
    log.info("fitting %d curves from %s (%d rows)", len(curves), path, len(points))
    analysis = run_protocol(curves, settings)
    analysis.warnings[:0] = warnings
    analysis.skipped[:0] = dropped
    analysis.summary["skipped_steps"] = len(analysis.skipped)
    if not cfg.fit_laws.figures:
        analysis.plots = {}
    write_report(analysis, settings, out, {"input": str(path), "rows": len(points), "curves": len(curves)})
    summary = {
        **analysis.summary,
        "input": str(path),
        "warnings": len(analysis.warnings),
        "skipped": [f"{s['step']} ({s['where']}): {s['reason']}" for s in analysis.skipped],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    counts = {
        "rows": len(points),
        "curves": len(curves),
        **{f"rows_{name}": len(df) for name, df in analysis.tables.items()},
    }
    return BuildResult(counts=counts, summary=summary)


def _log_headlines(summary: dict) -> None:
    for group, g in summary["groups"].items():
        log.info("%s: chosen %s", group, ", ".join(f"{sc} {e}" for sc, e in g["chosen_estimator"].items()))
        extra = g["extrapolation_extra_hours"].get("all")
        if extra:
            log.info(
                "%s, all actions: extra hours %s",
                group,
                "; ".join(f"{k}: {v['hours']} [{v['ci'][0]}, {v['ci'][1]}]" for k, v in extra.items()),
            )


@hydra.main(config_path=str(CONFIG_DIR), config_name="fit-laws", version_base="1.3")
def _main(cfg: DictConfig) -> None:
    def run() -> None:
        path = run_stage(cfg, "fit-laws", build)
        summary = json.loads((path / "manifest.json").read_text())["summary"]
        _log_headlines(summary)
        log.info("fit-laws report: %s", path / "report.md")

    user_errors_as_one_line("fit-laws", run)


def main() -> None:
    """Entry point: ``input=<csv>`` is the short form of ``fit_laws.input=<csv>``."""
    sys.argv = [f"fit_laws.{a}" if a.startswith("input=") else a for a in sys.argv]
    _main()
