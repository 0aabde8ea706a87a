"""Inputs later stages share: the log folder a finished validate artifact checked."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import MANIFEST


def validated_source(cfg: DictConfig, overrides: Sequence[str] = ()) -> tuple[Path, Path]:
    """(validate artifact folder, the log folder it checked); UserError when validate found it unusable."""
    validated = artifact_for("validate", cfg, overrides).require()
    summary = json.loads((validated / MANIFEST).read_text())["summary"]
    if not summary.get("usable", False):
        raise UserError(f"validate found {summary['source']} unusable; see {validated / 'report.md'}")
    return validated, Path(summary["source"])
