"""`e2e-scale status`: the study's stages in their derived order, each artifact for the composed config.

Study-scope stages show one row; run-scope stages (train, evaluate, closed-loop) show one row per run of
the grid, labelled with the run. Nothing is built or read beyond the completion markers.
"""

from __future__ import annotations

import sys

from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages.contract import Command
from e2e_scale.stages.dag import study_steps


def status_rows(cfg: DictConfig, overrides: list[str]) -> list[tuple[str, str, str, str]]:
    """(step, key, state, path) for every step of the study, in the order the pipeline runs them."""
    rows = []
    with registry.batch():  # one lookup per artifact, one walk per log folder
        for step in study_steps(cfg, overrides):
            try:
                art = step.artifact()
            except UserError as err:
                reason = str(err).split(";")[0]  # the first clause: the whole message is one stage run away
                rows.append((step.label, "-", f"unavailable: {reason[:80]}", "-"))
                continue
            state = "built" if art.complete else f"missing: {art.build_command}"
            rows.append((step.label, art.key, state, str(art.path)))
    return rows


def render(rows: list[tuple[str, str, str, str]]) -> str:
    header = ("step", "key", "state", "path")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(3)]
    return "\n".join(
        f"{s:<{widths[0]}}  {k:<{widths[1]}}  {st:<{widths[2]}}  {p}" for s, k, st, p in [header, *rows]
    )


class Status(Command):
    name = "status"
    help = "show every step of the study for the composed config, in order: key, path, built or not"

    def run(self, cfg: DictConfig) -> None:
        sys.stdout.write(render(status_rows(cfg, task_overrides())) + "\n")


COMMAND = Status()
