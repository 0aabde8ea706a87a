"""`e2e-scale train-evaluate dataset=<rung>`: train one run of the study, then evaluate it (one sweep job).

One rung x backbone x cameras x seed: ``train`` (resuming from its checkpoint in the work folder when a
requeued or restarted job finds one), then ``evaluate``, each through the artifact store, so a finished
job is a no-op and ``fit-laws`` finds its metrics without paths. It writes no artifact of its own. As a
Hydra multirun it is the study's sweep::

    e2e-scale train-evaluate -m dataset=16h,32h backbone=rn18,rn50 launcher=slurm

A study whose grid is not a product (``fit_laws.max_hours_by_cameras``: the paper's 3 cameras stop at
1024 h) is swept by index instead: ``study_run=i`` trains the i-th run of ``stages.grid.study_grid``, the grid
fit-laws looks for (``scripts/sweep_grid.py`` prints which form a config needs; ``make sweep`` uses it).

Under a submitit job with several tasks (``hydra.launcher.tasks_per_node``) every task trains (DDP) and
rank 0 evaluates.
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages.contract import Command
from e2e_scale.stages.grid import study_grid

log = logging.getLogger(__name__)


def selected_run(cfg: DictConfig) -> DictConfig:
    """This config's run, or with ``study_run=i`` the i-th run of the study's grid."""
    if cfg.study_run is None:
        return cfg
    grid = study_grid(cfg, task_overrides())
    i = int(cfg.study_run)
    if not 0 <= i < len(grid):
        raise UserError(f"study_run={i}: this study has {len(grid)} runs, 0 to {len(grid) - 1}")
    log.info("study run %d of %d: %s", i, len(grid), grid[i].label)
    return grid[i].cfg


def run(cfg: DictConfig) -> Path | None:
    """Train (or resume, or find finished) and evaluate; the evaluate artifact on rank 0, else None."""
    import torch.distributed as dist

    cfg = selected_run(cfg)
    train = registry.get("train")
    train.run(cfg)
    rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
    if rank != 0:
        return None
    path = registry.get("evaluate").run(cfg)
    log.info(
        "train-evaluate %s %s %s seed %s: done",
        cfg.dataset.name,
        cfg.backbone.name,
        cfg.cameras.name,
        cfg.train.seed,
    )
    return path


class TrainEvaluate(Command):
    name = "train-evaluate"
    help = "train then evaluate one run (resuming its checkpoint): the job of a `-m` sweep"

    def run(self, cfg: DictConfig) -> None:
        import torch.distributed as dist

        try:
            run(cfg)
        finally:
            if dist.is_available() and dist.is_initialized():
                dist.destroy_process_group()


COMMAND = TrainEvaluate()
