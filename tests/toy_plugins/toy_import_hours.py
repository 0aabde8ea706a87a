"""A toy stage (``e2e-scale import-hours``): the hours and sessions of the imported dataset, as a table.
One module: its reader, its stage and its ``STAGE`` line; a package offers it with
``[project.entry-points."e2e_scale.stages"] import-hours = "toy_import_hours"``."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage
from e2e_scale.stages.contract import Input, Reader, Stage
from e2e_scale.store import BuildResult


class ImportHoursReader(Reader):
    def table(self) -> pd.DataFrame:
        return pd.read_csv(self.path / "hours.csv")


class ImportHours(Stage):
    name = "import-hours"
    help = "a toy stage: the hours and sessions of the imported dataset"
    inputs = (Input("import"),)
    reader = ImportHoursReader

    def identity(self, cfg: DictConfig) -> tuple[str, dict]:
        return cfg.run_name, {}

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.source)  # a study of the synthetic world imports nothing

    def run(self, cfg: DictConfig) -> Path:
        imported = registry.read("import", cfg).summary

        def build(cfg, artifact, out):
            table = pd.DataFrame([{k: imported[k] for k in ("format", "sessions", "hours")}])
            table.to_csv(out / "hours.csv", index=False)
            return BuildResult(summary={"sessions": int(imported["sessions"])})

        return run_stage(cfg, self.name, build).path


STAGE = ImportHours()
