"""`e2e-scale pipeline`: the paper's whole study in one command, stage by stage through the artifact store.

generate (unless ``source=`` names real logs) -> validate -> split -> label -> make-splits -> plan ->
train + evaluate for every rung x backbone x camera set x seed of the grid (``fit_laws.backbones``,
``fit_laws.camera_sets``, ``seeds``) -> fit-laws -> closed-loop for every run -> report. Every step is the
stage's own build, keyed and published by the store, so a finished step is skipped, an interrupted one
(even SIGKILLed) starts again where its last checkpoint left it, and a second run does nothing. A step
that fails stops the pipeline with that stage's one-line error and the command that resumes it.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.markdown import markdown_table
from e2e_scale.stages._runner import run_stage, task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import STAGES, artifact_for, build_command, study_grid
from e2e_scale.store import Artifact

log = logging.getLogger(__name__)


@dataclass
class Step:
    """One stage run of the study: which stage, for which config, and what builds it."""

    stage: str
    label: str
    cfg: DictConfig
    overrides: list[str]

    def artifact(self) -> Artifact:
        return artifact_for(self.stage, self.cfg, self.overrides)


def _stage_runner(stage: str) -> Callable[[DictConfig], Path]:
    """The stage's ``run(cfg)``, or publishing its ``build`` when the module has no run of its own."""
    module = importlib.import_module(STAGES[stage].module or "")
    if hasattr(module, "run"):
        return module.run
    return lambda cfg: run_stage(cfg, stage, module.build)


def study_steps(cfg: DictConfig, overrides: list[str]) -> list[Step]:
    """The steps of the study in order (fit-laws and the report come after every run they read)."""
    p = cfg.pipeline
    data = ["validate", "split", "label", "make-splits"]
    if not cfg.source:
        data.insert(0, "generate")
    if p.plan:
        data.append("plan")
    steps = [Step(stage, stage, cfg, overrides) for stage in data]
    grid = study_grid(cfg, overrides)
    for run_cfg, run_overrides in grid:
        name = " ".join(o.split("=", 1)[1] for o in run_overrides[-4:])
        steps += [Step(stage, f"{stage} {name}", run_cfg, run_overrides) for stage in ("train", "evaluate")]
    steps.append(Step("fit-laws", "fit-laws", cfg, overrides))
    if p.closed_loop and STAGES["closed-loop"].module:
        for run_cfg, run_overrides in grid:
            name = " ".join(o.split("=", 1)[1] for o in run_overrides[-4:])
            steps.append(Step("closed-loop", f"closed-loop {name}", run_cfg, run_overrides))
    if p.report and "report" in STAGES and STAGES["report"].module:
        steps.append(Step("report", "report", cfg, overrides))
    return steps


def run(cfg: DictConfig) -> list[dict]:
    """Run every step that is not finished; one row per step (stage, what, status, seconds, path)."""
    overrides = task_overrides()
    resume = build_command("pipeline", overrides)
    steps = study_steps(cfg, overrides)
    rows, started = [], time.time()
    for i, step in enumerate(steps, 1):
        try:
            if not cfg.force and step.artifact().complete:
                rows.append({"step": i, "what": step.label, "status": "up to date", "seconds": 0.0})
                continue
            log.info("[%d/%d] %s", i, len(steps), step.label)
            t0 = time.time()
            path = _stage_runner(step.stage)(step.cfg)
        except UserError as err:
            raise UserError(f"{step.label} failed: {err} | after fixing it, resume with: {resume}") from None
        seconds = time.time() - t0
        log.info("[%d/%d] %s: done in %.1f s -> %s", i, len(steps), step.label, seconds, path)
        rows.append({"step": i, "what": step.label, "status": "built", "seconds": round(seconds, 1)})
    built = [r for r in rows if r["status"] == "built"]
    log.info(
        "pipeline: %d steps, %d built, %d up to date, %.1f s\n%s",
        len(rows),
        len(built),
        len(rows) - len(built),
        time.time() - started,
        markdown_table(pd.DataFrame(rows)) if built else "(nothing to do: every step is finished)",
    )
    return rows


@hydra.main(config_path=str(CONFIG_DIR), config_name="pipeline", version_base="1.3")
def main(cfg: DictConfig) -> None:
    user_errors_as_one_line("pipeline", lambda: run(cfg))
