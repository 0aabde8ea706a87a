"""Print the Hydra sweep overrides of a study's train-evaluate grid, for `make sweep`.

    .venv/bin/python scripts/sweep_grid.py profile=test 'fit_laws.backbones=[rn18,rn50]'
    dataset=0.0625h,0.125h,0.25h backbone=rn18,rn50 cameras=front train.seed=0
    .venv/bin/python scripts/sweep_grid.py profile=paper
    study_run=0,1,2,...,33

    .venv/bin/python scripts/sweep_grid.py --data-stages profile=demo
    generate validate split label make-splits plan held-out-frames

The grid is the one fit-laws looks for (stages.grid.study_grid): every rung of the composed ladder x
fit_laws.backbones x fit_laws.camera_sets x seeds, less the rungs fit_laws.max_hours_by_cameras leaves out,
so the sweep trains exactly the runs fit-laws then finds through the artifact store. A grid that is a
product prints as one sweep per dimension; any other (the paper's 3 cameras stop at 1024 h) as run indices
that train-evaluate looks up itself. ``--data-stages`` prints instead the study-scope stages a sweep builds
before its grid, in the order the stages' inputs give (stages.dag). Arguments are the same overrides the
stages get.
"""

from __future__ import annotations

import math
import sys

from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from e2e_scale.errors import UserError
from e2e_scale.stages.dag import data_stages
from e2e_scale.stages.grid import study_grid
from e2e_scale.study import compose

#: the sweep's dimensions, in the order they are printed
KEYS = ("dataset", "backbone", "cameras", "train.seed")


def _compose(overrides: list[str]):
    return compose(overrides, "train-evaluate")


def sweep_overrides(overrides: list[str]) -> list[str]:
    """``key=v1,v2,...`` for each dimension of the grid the composed config describes, or
    ``study_run=0,...,n-1`` when the grid is not their product."""
    grid = study_grid(_compose(overrides), overrides)
    values: dict[str, list[str]] = {k: [] for k in KEYS}
    for run in grid:
        for o in run.overrides:
            key, _, value = o.partition("=")
            if key in values and value not in values[key]:
                values[key].append(value)
    if math.prod(len(v) for v in values.values()) != len(grid):
        return ["study_run=" + ",".join(str(i) for i in range(len(grid)))]
    return [f"{k}={','.join(v)}" for k, v in values.items()]


def main(argv: list[str]) -> int:
    try:
        if argv[:1] == ["--data-stages"]:
            words = [s.name for s in data_stages(_compose(argv[1:]))]
        else:
            words = sweep_overrides(argv)
        sys.stdout.write(" ".join(words) + "\n")
    except (UserError, HydraException, OmegaConfBaseException) as err:
        line = " ".join(part.strip() for part in str(err).splitlines())
        sys.stderr.write(f"sweep_grid: error: {line}\n")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
