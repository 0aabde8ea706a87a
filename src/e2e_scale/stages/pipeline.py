"""`e2e-scale pipeline`: the paper's whole study in one command, stage by stage through the artifact store.

The steps come from the stages' declared inputs (``stages.dag.study_steps``): generate (unless ``source=``
names real logs) -> validate -> split -> label -> make-splits -> plan -> train + evaluate for every rung x
backbone x camera set x seed of the grid (``fit_laws.backbones``, ``fit_laws.camera_sets``, ``seeds``) ->
fit-laws -> closed-loop for every run -> report, and any stage registered beside them where its inputs put
it. With ``pipeline.plan_check`` the curated rung of plan-data's held-out test is trained and evaluated
with the study's seeds just before plan-data (:func:`plan_check_steps`), where the budget still holds it
once the study's steps are done.
Every step is the stage's own build, keyed and published by the store, so a finished step is
skipped, an interrupted one (even SIGKILLed) starts again where its last checkpoint left it, and a second
run does nothing. A step that fails stops the pipeline with that stage's one-line error and the
command that resumes it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.markdown import markdown_table
from e2e_scale.stages import registry
from e2e_scale.stages._runner import cpu_seconds, task_overrides
from e2e_scale.stages.contract import Command
from e2e_scale.stages.dag import Step, study_steps
from e2e_scale.stages.registry import build_command

log = logging.getLogger(__name__)


def _write_json(path: Path, doc: dict) -> None:
    """``doc`` as ``path`` in one rename (a reader sees the old file or the new one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=2, default=str))
    os.replace(tmp, path)


def size_to_budget(cfg: DictConfig, budget_s: float, overrides: list[str]) -> list[str]:
    """Probe this machine, shrink ``cfg`` in place where the study would run over ``budget_s``
    (training/budget.py), record the decision under ``<paths.root>/.sizing/``; the overrides applied.

    A root that was sized for the same budget and command keeps its decision: a resumed or repeated
    pipeline finds the artifacts it built, whatever the machine's load is this time."""
    from dataclasses import asdict

    from omegaconf import OmegaConf

    from e2e_scale.training import budget, hardware

    path = Path(str(cfg.paths.root)) / ".sizing" / "pipeline.json"
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        previous = {}
    if previous.get("budget_s") == budget_s and previous.get("command") == list(overrides):
        for key, value in previous["overrides"].items():
            OmegaConf.update(cfg, key, value)
        log.info(
            "budget %.0f s: this root's sizing of %s kept (%s)",
            budget_s,
            previous.get("sized_at", "before"),
            "; ".join(previous.get("steps", [])) or "nothing shrunk",
        )
        return [f"{k}={v}" for k, v in previous["overrides"].items()]
    sizing = budget.size_for(cfg, budget_s)
    for key, value in sizing.overrides.items():
        OmegaConf.update(cfg, key, value)
    doc = {
        **asdict(sizing),
        "command": list(overrides),
        "cpu_model": hardware.cpu_model(),
        "load": list(os.getloadavg()),
        "sized_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    _write_json(path, doc)
    log.info(
        "budget %.0f s: predicted %.0f s on this machine (%s); %s; after: %.0f s%s",
        budget_s,
        sizing.total_s,
        ", ".join(f"{k} {v:.3g}" for k, v in sizing.probe.items() if isinstance(v, float)),
        "; ".join(sizing.steps) or "nothing shrunk",
        sizing.after_s,
        "" if sizing.holds else " (still over budget at every floor)",
    )
    return [f"{k}={v}" for k, v in sizing.overrides.items()]


def check_share(rung_hours: float, min_hours: float, max_hours: float) -> float:
    """The share of one seed's training time a rung of ``rung_hours`` takes on the ladder: steps follow
    hours x epochs, and the schedule's epochs ``1 + log2(max / h)``."""
    sizes = [min_hours * 2**i for i in range(round(math.log2(max_hours / min_hours)) + 1)]
    cost = lambda h: h * (1.0 + math.log2(max_hours / h))  # noqa: E731
    return cost(rung_hours) / sum(cost(h) for h in sizes)


def plan_check_fits(
    cfg: DictConfig,
    sizing: dict,
    budget_s: float,
    rung_hours: float,
    elapsed_s: float | None = None,
    stages_left: Sequence[str] = (),
) -> tuple[bool, float]:
    """Whether the held-out test's curated runs (a train and an evaluate a seed, on a rung of
    ``rung_hours``) fit the budget beside the study: after its predicted time
    (``<root>/.sizing/pipeline.json``), or where it is under way after the ``elapsed_s`` it took plus the
    predicted time of the ``stages_left`` to run after the test; their predicted seconds."""
    predicted = sizing.get("predicted_s", {})
    seeds = cfg.fit_laws.seeds or [cfg.train.seed]
    check_seeds = cfg.plan_data.check.seeds or seeds
    per_seed = max(int(sizing.get("predicted_seeds") or 0), int(cfg.pipeline.budget_seeds), len(seeds), 1)
    lo, hi = float(cfg.ladder.min_hours), float(cfg.ladder.max_hours)
    n_rungs = round(math.log2(hi / lo)) + 1
    train = predicted.get("train", 0.0) / per_seed * check_share(rung_hours, lo, hi)
    evaluate = predicted.get("evaluate", 0.0) / per_seed / n_rungs
    # the curated rung's runs, and the natural rung's of seeds the grid does not train
    runs = len(check_seeds) + len(set(map(int, check_seeds)) - set(map(int, seeds)))
    extra = runs * (train + evaluate)
    if elapsed_s is None:
        after = float(sizing.get("after_s", sum(predicted.values())))
    else:  # a predicted figure may cover several stages ("split+make-splits+...+report")
        after = elapsed_s + sum(v for k, v in predicted.items() if set(k.split("+")) & set(stages_left))
    return after + extra <= budget_s, extra


#: the label's end of a held-out test's step (:func:`plan_check_steps`)
PLAN_CHECK = " (plan check)"


def plan_check_steps(cfg: DictConfig, steps: list[Step]) -> list[Step]:
    """``steps`` with the held-out test's runs before plan-data (before the report where plan-data is off):
    the curated rung's train and evaluate runs, and its natural rung's where the grid lacks them, after
    the study-scope steps they read that the study does not build (the curated rung's make-splits)."""
    names = [s.stage for s in steps]
    first_train = names.index("train") if "train" in names else len(steps)
    upstream = [s.stage for s in steps[:first_train]]  # the study-scope steps a run reads
    have = {(s.stage, s.artifact().key) for s in steps if s.stage in ("train", "evaluate", *upstream)}
    extra = []
    for r in registry.get("plan-data").check_runs(cfg, task_overrides()):  # type: ignore[attr-defined]
        for stage in upstream:  # the curated rung's own make-splits (its key names the rung)
            step = Step(stage, f"{stage}{PLAN_CHECK}", r.cfg, list(r.overrides))
            if (stage, step.artifact().key) not in have:
                have.add((stage, step.artifact().key))
                extra.append(step)
        for stage in ("train", "evaluate"):
            step = Step(
                stage,
                f"{stage} {r.rung} {r.backbone} {r.cameras} s{r.seed}{PLAN_CHECK}",
                r.cfg,
                list(r.overrides),
            )
            if (stage, step.artifact().key) not in have:
                extra.append(step)
    at = (
        names.index("plan-data")
        if "plan-data" in names
        else names.index("report")
        if "report" in names
        else len(steps)
    )
    return steps[:at] + extra + steps[at:]


def _plan_check_fits_now(
    cfg: DictConfig, overrides: list[str], elapsed_s: float, stages_left: Sequence[str]
) -> bool:
    """Whether plan-data's held-out test fits ``pipeline.budget_s`` after the ``elapsed_s`` the study took
    so far and the predicted time of its ``stages_left`` (decided where the test's steps begin, so a
    machine faster or slower than its probe counts as it ran). The decision is kept with the root's
    sizing, so a repeated pipeline finds what it built."""
    path = Path(str(cfg.paths.root)) / ".sizing" / "pipeline.json"
    sizing = json.loads(path.read_text())
    budget_s = float(cfg.pipeline.budget_s)
    if "plan_check" in sizing:
        fits, extra = bool(sizing["plan_check"]), sizing["plan_check_s"]
        spent = sizing["spent_before_check_s"]
    else:
        hours = registry.get("plan-data").check_runs(cfg, overrides)[0].hours  # type: ignore[attr-defined]
        fits, extra = plan_check_fits(cfg, sizing, budget_s, hours, elapsed_s, stages_left)
        spent = elapsed_s
        decision = {"plan_check": fits, "plan_check_s": extra, "spent_before_check_s": round(elapsed_s, 1)}
        _write_json(path, {**sizing, **decision})
    log.info(
        "budget %.0f s: %.0f s spent before plan-data's held-out test (%.0f s predicted; then %s); %s",
        budget_s,
        spent,
        extra,
        ", ".join(dict.fromkeys(stages_left)) or "nothing",
        "runs" if fits else "left out: over the budget (pipeline.plan_check=false)",
    )
    return fits


def run(cfg: DictConfig) -> list[dict]:
    """Run every step that is not finished; one row per step (stage, what, status, seconds, path)."""
    began = time.time()
    overrides = task_overrides()
    if cfg.pipeline.budget_s is not None:
        overrides = overrides + size_to_budget(cfg, float(cfg.pipeline.budget_s), overrides)
    resume = build_command("pipeline", overrides)
    steps = study_steps(cfg, overrides)
    if cfg.pipeline.plan_check:
        steps = plan_check_steps(cfg, steps)
    rows, started = [], time.time()
    decided = cfg.pipeline.budget_s is None or not cfg.pipeline.plan_check
    i = 0
    while i < len(steps):
        step = steps[i]
        i += 1
        if not decided and step.label.endswith(PLAN_CHECK):
            decided = True
            left = [s.stage for s in steps[i:] if not s.label.endswith(PLAN_CHECK)]
            if not _plan_check_fits_now(cfg, overrides, time.time() - began, left):
                # the rest without the test: plan-data and the report keyed as a study without it
                cfg.pipeline.plan_check = False
                overrides = [*overrides, "pipeline.plan_check=false"]
                steps = steps[: i - 1] + study_steps(cfg, overrides)[i - 1 :]
                step = steps[i - 1]
        try:
            if not cfg.force and step.artifact().complete:
                rows.append(
                    {"step": i, "what": step.label, "status": "up to date", "seconds": 0.0, "cpu_s": 0.0}
                )
                continue
            log.info("[%d/%d] %s", i, len(steps), step.label)
            t0, c0 = time.time(), cpu_seconds()
            path = registry.get(step.stage).run(step.cfg)
        except UserError as err:
            raise UserError(f"{step.label} failed: {err} | after fixing it, resume with: {resume}") from None
        seconds, cpu = time.time() - t0, cpu_seconds() - c0
        log.info(
            "[%d/%d] %s: done in %.1f s (%.1f CPU s) -> %s", i, len(steps), step.label, seconds, cpu, path
        )
        rows.append(
            {
                "step": i,
                "what": step.label,
                "status": "built",
                "seconds": round(seconds, 1),
                "cpu_s": round(cpu, 1),
            }
        )
    built = [r for r in rows if r["status"] == "built"]
    log.info(
        "pipeline: %d steps, %d built, %d up to date, %.1f s, %.1f CPU s, load average %s\n%s",
        len(rows),
        len(built),
        len(rows) - len(built),
        time.time() - started,
        sum(r["cpu_s"] for r in rows),
        " ".join(f"{x:.2f}" for x in os.getloadavg()),
        markdown_table(pd.DataFrame(rows)) if built else "(nothing to do: every step is finished)",
    )
    return rows


class Pipeline(Command):
    name = "pipeline"
    help = "the whole study, generate to report, stage by stage through the artifact store"

    def run(self, cfg: DictConfig) -> None:
        run(cfg)


COMMAND = Pipeline()
