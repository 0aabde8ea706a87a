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
from e2e_scale.laws.bootstrap import BootstrapSpec
from e2e_scale.laws.data import SCENARIO_ORDER, build_curves, read_points
from e2e_scale.laws.report import write_report
from e2e_scale.stages._runner import run_stage, task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import evaluation_grid
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)


def settings_from(cfg: DictConfig) -> ProtocolSettings:
    """The pure protocol settings from the ``fit_laws`` config section."""
    f = cfg.fit_laws
    if len(f.cameras_compare) != 2:
        raise UserError(
            f"fit_laws.cameras_compare={list(f.cameras_compare)}: give two camera counts, e.g. [1, 3]"
        )
    b = f.bootstrap
    settings = ProtocolSettings(
        metric=str(f.metric).lower(),
        estimators=tuple(str(e).upper() for e in f.estimators),
        selection_fit_rungs=int(f.selection_fit_rungs),
        selection_val_rungs=int(f.selection_val_rungs),
        tie_tolerance=float(f.tie_tolerance),
        fallback_estimator=str(f.fallback_estimator).upper(),
        holdout_fit_rungs=int(f.holdout_fit_rungs),
        improvements_pct=tuple(float(p) for p in f.improvements_pct),
        extrapolation_base=str(f.extrapolation_base),
        points_rungs=tuple(int(k) for k in f.points_rungs),
        points_estimator=str(f.points_estimator).upper(),
        metrics=tuple(str(m).lower() for m in f.metrics),
        metrics_scenario=str(f.metrics_scenario),
        metrics_estimator=str(f.metrics_estimator).upper(),
        baseline_backbone=str(f.baseline_backbone),
        larger_backbone=str(f.larger_backbone),
        cameras_compare=(int(f.cameras_compare[0]), int(f.cameras_compare[1])),
        cameras_rung_hours=float(f.cameras_rung_hours),
        bootstrap=BootstrapSpec(
            replicates=int(b.replicates), method=str(b.method), level=float(b.level), seed=int(b.seed)
        ),
    )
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
    curves, warnings = build_curves(points)
    log.info("fitting %d curves from %s (%d rows)", len(curves), path, len(points))
    analysis = run_protocol(curves, settings)
    analysis.warnings[:0] = warnings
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
