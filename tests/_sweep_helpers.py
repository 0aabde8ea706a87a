"""Shared pieces of the sweep tests (local launcher, SLURM): a profile=test world and the sweep command.

The world's data stages run in this process through the store, so a second module asking for the same
root finds every artifact finished (a no-op); the sweeps run as the user runs them, as a subprocess.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.stages import dag, registry
from e2e_scale.stages.grid import study_grid

REPO = Path(__file__).resolve().parents[1]
#: a tiny, quick run: every sweep job trains 4 steps of 8 samples with one thread
TINY = [
    "model.planner_width=64",
    "train.batch_size=8",
    "train.checkpoint_every=2",
    "train.max_steps=4",
    "train.threads=1",
    "train.progress=false",
    "evaluate.figure_samples=2",
]


def build_world(root: Path) -> list[str]:
    """The study's data stages (in the order dag derives) on profile=test (3 rungs); the overrides."""
    common = ["profile=test", f"paths.root={root}"]
    for stage in dag.data_stages(composed(*common)):
        assert main([stage.name, *common]) == 0, stage.name
    return common


def grid_overrides(*overrides: str) -> list[str]:
    """What `make sweep` passes: scripts/sweep_grid.py's dataset=..., backbone=..., ... for the config."""
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "sweep_grid.py"), *overrides],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return out.stdout.split()


def sweep(launcher: str, *overrides: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """`e2e-scale train-evaluate -m launcher=<launcher> ...` as a subprocess, its output captured."""
    cmd = [sys.executable, "-m", "e2e_scale.cli", "train-evaluate", "-m", f"launcher={launcher}", *overrides]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)


def popen_sweep(launcher: str, *overrides: str, log: Path) -> subprocess.Popen:
    """The same sweep in the background, its output in ``log``."""
    cmd = [sys.executable, "-m", "e2e_scale.cli", "train-evaluate", "-m", f"launcher={launcher}", *overrides]
    with log.open("w") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, text=True, cwd=REPO)


def composed(*overrides: str, stage: str = "fit-laws"):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(stage, overrides=list(overrides))


def evaluation_grid(*overrides: str) -> dict[str, bool]:
    """Run name -> finished, for every evaluate run fit-laws looks for under these overrides."""
    runs = study_grid(composed(*overrides), list(overrides))
    return {a.name: a.complete for a in (registry.artifact_for("evaluate", r.cfg, r.overrides) for r in runs)}
