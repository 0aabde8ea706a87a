"""`e2e-scale status`: every stage's artifact for the composed config, built or not."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.stages._runner import task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import STAGES, artifact_for


def status_rows(cfg: DictConfig, overrides: list[str]) -> list[tuple[str, str, str, str]]:
    """(stage, key, state, path) for every stage that writes an artifact."""
    rows = []
    for spec in STAGES.values():
        if not spec.produces_artifact:
            continue
        if spec.identity is None:
            rows.append((spec.name, "-", f"not built yet (issue #{spec.issue})", "-"))
            continue
        try:
            art = artifact_for(spec.name, cfg, overrides)
        except UserError as err:
            reason = str(err).split(";")[0]  # the first clause: the full message is one run of the stage away
            rows.append((spec.name, "-", f"unavailable: {reason[:80]}", "-"))
            continue
        state = "built" if art.complete else f"missing: {art.build_command}"
        rows.append((spec.name, art.key, state, str(art.path)))
    return rows


@hydra.main(config_path=str(CONFIG_DIR), config_name="status", version_base="1.3")
def main(cfg: DictConfig) -> None:
    def show() -> None:
        rows = status_rows(cfg, task_overrides())
        widths = [max(len(r[i]) for r in [("stage", "key", "state", "path"), *rows]) for i in range(3)]
        out = [f"{'stage':<{widths[0]}}  {'key':<{widths[1]}}  {'state':<{widths[2]}}  path"]
        out += [f"{s:<{widths[0]}}  {k:<{widths[1]}}  {st:<{widths[2]}}  {p}" for s, k, st, p in rows]
        sys.stdout.write("\n".join(out) + "\n")

    user_errors_as_one_line("status", show)
