"""A tiny finished study for the report, notebook and pipeline tests: every stage, seconds per rung.

``build_tiny_study(root)`` runs the real stages through the CLI on the test world (profile=test: a 0.5 h
world, rungs 0.0625, 0.125 and 0.25 h) with a small model trained for a few steps, evaluate, fit-laws (a
short bootstrap) and, optionally, one short closed-loop run of the smallest rung. ``TINY_STUDY`` are the
overrides every stage of that study is run with, so another test can compose the same config (or run
``e2e-scale pipeline`` on it). ``tiny_study_once(tmp_path_factory)`` builds it once per test session and
hands every later caller the same root: wrap it in a fixture of your module, e.g.::

    @pytest.fixture(scope="module")
    def tiny_study(tmp_path_factory):
        return tiny_study_once(tmp_path_factory)  # (root, overrides, seconds per step)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from e2e_scale.cli import main  # noqa: E402

RUNGS = ("0.0625h", "0.125h", "0.25h")
#: overrides of every stage of the tiny study (besides profile=test and paths.root)
TINY_STUDY = [
    "model.planner_width=64",
    "train.batch_size=8",
    "train.max_steps=3",
    "train.checkpoint_every=1000",
    "train.progress=false",
    "evaluate.figure_samples=3",
    "fit_laws.bootstrap.replicates=20",
    "closed_loop.scenarios=[motorway]",
    "closed_loop.length_km=0.05",
    "closed_loop.instances=1",
    "closed_loop.ring_scale=0.3",
    "closed_loop.rollout_steps=4",
]

_BUILT: dict[tuple[str, bool], tuple[Path, list[str], dict[str, float]]] = {}


def study_overrides(root: Path) -> list[str]:
    return ["profile=test", f"paths.root={root}", *TINY_STUDY]


def build_tiny_study(root: Path, closed_loop: bool = True) -> tuple[list[str], dict[str, float]]:
    """Build the tiny study under ``root``; returns its overrides and the seconds each step took."""
    args = study_overrides(root)
    seconds: dict[str, float] = {}

    def step(name: str, argv: list[str]) -> None:
        t0 = time.perf_counter()
        assert main(argv) == 0, f"{name} failed: e2e-scale {' '.join(argv)}"
        seconds[name] = round(time.perf_counter() - t0, 2)

    from e2e_scale.stages.dag import study_steps
    from e2e_scale.study import compose

    # the study's own order (stages.dag), each step through the CLI as a user types it; the report is the
    # tests' to build, and closed-loop drives only the smallest rung (the slow part of a study)
    for s in study_steps(compose(args, "pipeline"), args):
        if s.stage == "report" or (s.stage == "closed-loop" and (not closed_loop or s.run.rung != RUNGS[0])):
            continue
        name = s.stage if s.run is None else f"{s.stage} {s.run.rung}"
        step(name, [s.stage, *s.overrides])
    return args, seconds


def tiny_study_once(
    factory: pytest.TempPathFactory, closed_loop: bool = True
) -> tuple[Path, list[str], dict[str, float]]:
    """The tiny study, built on first use in this test session and shared by every later caller."""
    key = (str(factory.getbasetemp()), closed_loop)
    if key not in _BUILT:
        root = factory.mktemp("tiny-study")
        args, seconds = build_tiny_study(root, closed_loop)
        _BUILT[key] = (root, args, seconds)
    return _BUILT[key]
