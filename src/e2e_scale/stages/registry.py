"""Every stage of the pipeline: its one-line help, where it lives, and what keys its artifact.

Kept free of heavy imports so `e2e-scale --help` and `e2e-scale status` start instantly.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.store import Artifact, artifact_key, content_key

#: identity(cfg) -> (artifact name, config subset that affects the output, upstream stage names)
Identity = Callable[[DictConfig], tuple[str, Any, Sequence[str]]]


@dataclass(frozen=True)
class StageSpec:
    name: str
    help: str
    module: str | None = None  # None: not built yet
    issue: int | None = None
    schema_version: int = 1
    identity: Identity | None = None
    produces_artifact: bool = True


def _generate_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    return cfg.run_name, {"world": to_container(cfg.world), "camera": to_container(cfg.camera)}, []


def source_fingerprint(source: Path) -> str:
    """Names, sizes and modification times of a log folder's files: a changed file changes the key."""
    if not source.is_dir():
        raise UserError(f"source={source} is not a directory; point it at a log folder")
    entries = []
    for dirpath, _dirs, files in os.walk(source):
        for fname in files:
            st = (Path(dirpath) / fname).stat()
            entries.append((os.path.relpath(Path(dirpath) / fname, source), st.st_size, st.st_mtime_ns))
    return content_key({"files": sorted(entries)})


def _validate_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    checks = to_container(cfg.validate)
    if cfg.source:
        source = Path(cfg.source).resolve()
        return source.name, {"source": str(source), "fingerprint": source_fingerprint(source), **checks}, []
    return f"generate-{cfg.run_name}", checks, ["generate"]


def _split_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    # workers and the map figure's sampling do not change the tables
    subset = {k: v for k, v in to_container(cfg.split).items() if k not in ("workers", "map_stride")}
    return cfg.run_name, subset, ["validate"]


def _make_splits_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    return cfg.run_name, {"ladder": to_container(cfg.ladder)}, ["split"]


STAGES: dict[str, StageSpec] = {
    spec.name: spec
    for spec in [
        StageSpec(
            "generate",
            "synthesise the default data source: maps, 10 Hz sessions, ODD tags, camera frames",
            module="e2e_scale.stages.generate",
            issue=2,
            identity=_generate_identity,
        ),
        StageSpec(
            "validate",
            "check a log folder against the data contract and quarantine defective sessions",
            module="e2e_scale.stages.validate",
            issue=2,
            identity=_validate_identity,
        ),
        StageSpec(
            "split",
            "geofenced, ODD-balanced train/val/test split on H3 cells",
            module="e2e_scale.stages.split",
            issue=3,
            identity=_split_identity,
        ),
        StageSpec("label", "action labels (lane keep/change, turn) from vector maps", issue=4),
        StageSpec(
            "make-splits",
            "cumulative, nested training splits in powers of two",
            module="e2e_scale.stages.make_splits",
            issue=3,
            identity=_make_splits_identity,
        ),
        StageSpec("train", "train the trajectory model on one rung of the ladder", issue=5),
        StageSpec("evaluate", "ADE, FDE and MR@2m per action type on the test split", issue=5),
        StageSpec("plan", "print the compute cost of a training grid", issue=5),
        StageSpec("fit-laws", "fit the M1-M4 scaling laws and write the paper's tables and figures", issue=6),
        StageSpec("closed-loop", "drive the model in a simulator loop and report MDBF", issue=7),
        StageSpec("pipeline", "the whole study, stage by stage, through the artifact store", issue=8),
        StageSpec(
            "status",
            "show every stage's artifact for the composed config: key, path, built or not",
            module="e2e_scale.stages.status",
            produces_artifact=False,
        ),
    ]
}


def build_command(stage: str, overrides: Sequence[str]) -> str:
    """The command that builds ``stage`` for the same config the user composed."""
    kept = [o for o in overrides if not o.startswith(("force=", "hydra.", "source="))]
    return " ".join(["e2e-scale", stage, *kept])


def artifact_for(stage: str, cfg: DictConfig, overrides: Sequence[str] = ()) -> Artifact:
    """The artifact ``stage`` writes for the composed config, with its upstream artifacts resolved."""
    spec = STAGES[stage]
    if spec.identity is None:
        raise UserError(f"stage '{stage}' is not built yet (issue #{spec.issue})")
    name, subset, upstream = spec.identity(cfg)
    inputs = {up: artifact_for(up, cfg, overrides) for up in upstream}
    return Artifact(
        stage=stage,
        name=str(name),
        key=artifact_key(stage, spec.schema_version, subset, inputs),
        root=Path(cfg.paths.root),
        inputs=inputs,
        build_command=build_command(stage, overrides),
    )
