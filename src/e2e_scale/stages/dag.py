"""The study's order, derived once from the stages' declared inputs.

``pipeline`` runs :func:`study_steps`, ``status`` lists them, the report and ``e2e_scale.study`` find
artifacts in that order, and the sweep's data stages (``scripts/sweep_grid.py --data-stages``) come from it
too: nobody writes the order by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages.contract import RUN, Stage
from e2e_scale.stages.grid import RunSpec, study_grid
from e2e_scale.store import Artifact


def study_order() -> list[Stage]:
    """Every stage that is a step of the study, upstream first.

    Among the stages ready at a point, the cheap study-scope ones go first (the data stages before the grid
    of runs), then registration order: generate, validate, split, label, make-splits, plan, any added data
    stage, then train and evaluate, fit-laws, closed-loop, the report.
    """
    every = registry.stages()
    steps = {n: s for n, s in every.items() if s.study_step}
    needs = {n: {i.stage for i in s.inputs if i.stage in steps and i.stage != n} for n, s in steps.items()}
    rank = {n: (s.scope == RUN or s.volatile, i) for i, (n, s) in enumerate(steps.items())}
    order: list[Stage] = []
    done: set[str] = set()
    while len(order) < len(steps):
        ready = [n for n in steps if n not in done and needs[n] <= done]
        if not ready:
            raise UserError(f"the stages' inputs form a cycle: {' -> '.join(_cycle(needs, done))}")
        first = min(ready, key=rank.__getitem__)
        order.append(steps[first])
        done.add(first)
    return order


def _cycle(needs: dict[str, set[str]], done: set[str]) -> list[str]:
    """One cycle among the stages not yet ordered, as the names along it (the first repeated at the end)."""
    path = [min(n for n in needs if n not in done)]
    while True:
        nxt = min(n for n in needs[path[-1]] if n not in done)
        if nxt in path:
            return [*path[path.index(nxt) :], nxt]
        path.append(nxt)


def data_stages(cfg: DictConfig) -> list[Stage]:
    """The enabled study-scope stages before the first run-scope one (what a sweep builds up front)."""
    out = []
    for stage in study_order():
        if stage.scope == RUN:
            break
        if stage.enabled(cfg):
            out.append(stage)
    return out


@dataclass(eq=False)
class Step:
    """One stage run of the study: which stage, for which config (a run of the grid or the study's own)."""

    stage: str
    label: str
    cfg: DictConfig
    overrides: list[str]
    run: RunSpec | None = None

    def artifact(self) -> Artifact:
        return registry.artifact_for(self.stage, self.cfg, self.overrides)


def study_steps(
    cfg: DictConfig, overrides: Sequence[str] = (), grid: list[RunSpec] | None = None
) -> list[Step]:
    """Every step of the study in order. Consecutive run-scope stages go run by run (train then evaluate of
    one run before the next run), so the first metrics exist early; study-scope stages come once."""
    overrides = list(overrides)
    order = [s for s in study_order() if s.enabled(cfg)]
    runs = study_grid(cfg, overrides) if grid is None else grid
    steps: list[Step] = []
    i = 0
    while i < len(order):
        if order[i].scope != RUN:
            steps.append(Step(order[i].name, order[i].name, cfg, overrides))
            i += 1
            continue
        group = []
        while i < len(order) and order[i].scope == RUN:
            group.append(order[i])
            i += 1
        for run in runs:
            steps += [Step(s.name, f"{s.name} {run.label}", run.cfg, list(run.overrides), run) for s in group]
    return steps
