"""`e2e-scale fit-laws`: the scaling laws M1-M4 and every analysis of the paper, on a table of metrics.

Input: ``fit_laws.input=<csv>`` (short form ``input=<csv>``) with columns ``hours``, ``value`` and any of
``metric``, ``scenario``, ``backbone``, ``cameras``, ``seed`` (and optionally ``achieved_hours``, the hours a
rung really holds, which the laws are fitted at, and ``lo``/``hi``, an interval shown beside each value).
Without ``input``, the study's evaluate runs: their metrics (``points.csv``, fitted at each rung's achieved
hours) and their bootstrap replicates (``replicates.parquet``), which every fit's bootstrap resamples.
Output: ``report.md`` with every table,
the skipped protocol steps and why, ``tables/*.csv|md``, ``figures/*.png`` and a manifest summary with
the headline numbers (chosen estimator per scenario, hours for each FDE improvement with intervals).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError

if TYPE_CHECKING:
    from e2e_scale.laws.analyses import ProtocolSettings
from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.stages.grid import study_grid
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
    from e2e_scale.laws.analyses import ProtocolSettings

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
    """Concatenate the metrics.csv of every finished evaluate run of the grid into ``path`` (and their
    bootstrap replicates into ``replicates.parquet`` beside it); list the runs that are missing."""
    from e2e_scale.laws.data import SCENARIO_ORDER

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
    metrics = pd.concat([registry.reader_of(a).metrics() for a in done], ignore_index=True)
    metrics = metrics[(metrics["split"] == cfg.fit_laws.split) & metrics["scenario"].isin(SCENARIO_ORDER)]
    metrics.to_csv(path, index=False)
    reps = [registry.reader_of(a).replicates() for a in done]
    reps = [
        r[(r["split"] == cfg.fit_laws.split) & r["scenario"].isin(SCENARIO_ORDER)] for r in reps if len(r)
    ]
    if reps:
        pd.concat(reps, ignore_index=True).to_parquet(path.parent / "replicates.parquet", index=False)
    else:
        log.warning(
            "no evaluate run carries bootstrap replicates (built before them): values fitted as exact"
        )
    log.info("fitting the metrics of %d of %d evaluate runs", len(done), len(grid))
    return path


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    from e2e_scale.laws.analyses import run_protocol
    from e2e_scale.laws.data import attach_draws, build_curves, read_points
    from e2e_scale.laws.report import write_report

    settings = settings_from(cfg)
    if cfg.fit_laws.input:
        path = Path(cfg.fit_laws.input).resolve()
    else:  # the finished evaluate artifacts of this config's grid, in fit-laws' long format
        path = collect_evaluations(cfg, out / "points.csv")
    points = read_points(path)
    dropped: list[dict[str, str]] = []
    curves, warnings = build_curves(points, dropped)
    reps_path = out / "replicates.parquet"
    if not cfg.fit_laws.input and reps_path.is_file():
        curves = attach_draws(curves, pd.read_parquet(reps_path))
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
        "warning_messages": list(analysis.warnings),  # the report shows them (it never parses report.md)
        "interval_notes": list(analysis.notes),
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


def evaluation_grid(cfg: DictConfig, overrides: Sequence[str] = ()) -> list[Artifact]:
    """The evaluate artifacts of every rung x backbone x camera set x seed the fit-laws config asks for."""
    return [registry.artifact_for("evaluate", r.cfg, r.overrides) for r in study_grid(cfg, overrides)]


def file_fingerprint(path: Path) -> str:
    """SHA-1 of a file's bytes: the same numbers give the same key wherever the file lives."""
    if not path.is_file():
        raise UserError(
            f"fit_laws.input={path}: no such file; give a CSV with columns hours,value[,metric,"
            "scenario,backbone,cameras,seed]"
        )
    digest = hashlib.sha1()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


class FitLawsReader(Reader):
    """The fitted laws: every table as a DataFrame, the points fitted, the headline summary."""

    def tables(self) -> dict[str, pd.DataFrame]:
        """``tables/<name>.csv`` by name (an empty table is an empty DataFrame)."""
        out = {}
        for path in sorted((self.path / "tables").glob("*.csv")):
            try:
                out[path.stem] = pd.read_csv(path)
            except pd.errors.EmptyDataError:  # a table with no rows is written as an empty file
                out[path.stem] = pd.DataFrame()
        return out

    def points(self) -> pd.DataFrame:
        """The long table fitted: the study's ``points.csv``, or the CSV given with ``fit_laws.input``."""
        path = self.path / "points.csv"
        if not path.is_file():
            path = Path(self.summary.get("input", ""))
        return pd.read_csv(path) if path.is_file() else pd.DataFrame()

    def replicates(self) -> pd.DataFrame:
        """evaluate's bootstrap replicates the fits resampled (empty for a CSV input or old runs)."""
        path = self.path / "replicates.parquet"
        return pd.read_parquet(path) if path.is_file() else pd.DataFrame()

    def figures(self) -> list[Path]:
        return sorted((self.path / "figures").glob("*.png"))


class FitLaws(Stage):
    name = "fit-laws"
    help = "fit the M1-M4 scaling laws and write the paper's tables and figures"
    inputs = (Input("evaluate", fan_in=True),)
    volatile = True  # keyed by which evaluate runs are finished
    schema_version = 2  # 2: laws fitted at achieved hours with evaluate's replicates resampled; a rungs table
    reader = FitLawsReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        subset = section(cfg.fit_laws, exclude=("input",))
        # keys added at their default leave the key as it was: the paper's rule, every backbone per camera set
        if subset.get("selection") == "select":
            del subset["selection"]
        if not subset.get("backbones_by_cameras"):
            subset.pop("backbones_by_cameras", None)
        if cfg.fit_laws.input:
            path = Path(cfg.fit_laws.input).resolve()
            return path.stem, {"input_sha1": file_fingerprint(path), **subset}
        grid = evaluation_grid(cfg, registry.current_overrides())
        done = [a for a in grid if a.complete]
        if not done:
            raise UserError(
                f"no finished evaluate artifact for this config's ladder ({len(grid)} runs expected; first: "
                f"{grid[0].build_command if grid else 'none'}); train and evaluate the rungs, or pass your "
                "metrics as a CSV with input=path.csv (columns hours,value[,metric,scenario,backbone,cameras,"
                "seed], e.g. examples/fit_laws_ladder.csv)"
            )
        # the key follows exactly which evaluations exist: a new rung evaluated gives a new fit
        return f"{cfg.run_name}-study", {"evaluations": sorted((a.name, a.key) for a in done), **subset}

    def prepare_argv(self, argv: list[str]) -> list[str]:
        """``input=<csv>`` is the short form of ``fit_laws.input=<csv>``."""
        return [f"fit_laws.{a}" if a.startswith("input=") else a for a in argv]

    def run(self, cfg: DictConfig) -> Path:
        built = run_stage(cfg, "fit-laws", build)
        _log_headlines(built.summary)
        log.info("fit-laws report: %s", built.path / "report.md")
        return built.path


STAGE = FitLaws()
