"""Every stage of the pipeline: its one-line help, where it lives, and what keys its artifact.

Kept free of heavy imports so `e2e-scale --help` and `e2e-scale status` start instantly.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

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
    subset = {"world": to_container(cfg.world), "camera": to_container(cfg.camera)}
    gen = to_container(cfg.generate)
    if gen.get("recovery"):  # recovery clips change the world; without them the key stays what it was
        subset["recovery"] = {k: v for k, v in gen.items() if k.startswith("recovery")}
    return cfg.run_name, subset, []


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
    # workers do not change the verdicts
    checks = {k: v for k, v in to_container(cfg.validate).items() if k != "workers"}
    if cfg.source:
        source = Path(cfg.source).resolve()
        return source.name, {"source": str(source), "fingerprint": source_fingerprint(source), **checks}, []
    return f"generate-{cfg.run_name}", checks, ["generate"]


def _split_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    # workers and the map figure's sampling do not change the tables
    subset = {k: v for k, v in to_container(cfg.split).items() if k not in ("workers", "map_stride")}
    return cfg.run_name, subset, ["validate"]


def _label_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    # workers do not change the labels
    return cfg.run_name, {k: v for k, v in to_container(cfg.label).items() if k != "workers"}, ["validate"]


def _make_splits_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    return cfg.run_name, {"ladder": to_container(cfg.ladder)}, ["split"]


def file_fingerprint(path: Path) -> str:
    """SHA-1 of a file's bytes: the same numbers give the same key wherever the file lives."""
    if not path.is_file():
        raise UserError(
            f"fit_laws.input={path}: no such file; give a CSV with columns hours,value[,metric,"
            "scenario,backbone,cameras,seed]"
        )
    digest = hashlib.sha1()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def current_overrides() -> list[str]:
    """The user's command-line overrides when running under Hydra (to repeat them in build commands)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:  # not under Hydra: a direct call from Python
        return []


def run_config(
    cfg: DictConfig, rung: str, hours: float, backbone: str, cameras: str, seed: int
) -> DictConfig:
    """The composed config with another rung, backbone, camera set and seed, as `dataset=` etc. would give."""
    from e2e_scale.config import CONFIG_DIR

    run = cfg.copy()
    for group, option in (("backbone", backbone), ("cameras", cameras)):
        path = CONFIG_DIR / group / f"{option}.yaml"
        if not path.is_file():
            raise UserError(
                f"fit_laws: unknown {group} '{option}' (configs/{group}/ has "
                f"{sorted(p.stem for p in path.parent.glob('*.yaml'))})"
            )
        run[group] = OmegaConf.merge(run[group], OmegaConf.load(path))
    run.dataset.name, run.dataset.hours = rung, float(hours)
    run.train.seed = int(seed)
    return run


#: overrides a run of the grid sets itself (the user's own values of these do not apply to it)
RUN_OVERRIDE_PREFIXES = ("dataset=", "backbone=", "cameras=", "train.seed=", "seeds=", "fit_laws.")


def study_grid(cfg: DictConfig, overrides: Sequence[str] = ()) -> list[tuple[DictConfig, list[str]]]:
    """Every rung x backbone x camera set x seed of the study (fit_laws.backbones/camera_sets/seeds):
    each run's composed config and the overrides that build it from the command line."""
    from e2e_scale.geo.ladder import ladder_sizes, rung_name

    f = cfg.fit_laws
    backbones = list(f.backbones) if f.backbones else [str(cfg.backbone.name)]
    camera_sets = list(f.camera_sets) if f.camera_sets else [str(cfg.cameras.name)]
    seeds = list(f.seeds) if f.seeds else [int(cfg.train.seed)]
    kept = [o for o in overrides if not o.startswith(RUN_OVERRIDE_PREFIXES)]
    grid = []
    caps = dict(f.max_hours_by_cameras or {})
    for hours in ladder_sizes(cfg.ladder.min_hours, cfg.ladder.max_hours):
        name = rung_name(hours)
        for backbone in backbones:
            for cameras in camera_sets:
                if hours > float(caps.get(cameras, math.inf)):
                    continue
                for seed in seeds:
                    run = run_config(cfg, name, hours, backbone, cameras, seed)
                    extra = [
                        f"dataset={name}",
                        f"backbone={backbone}",
                        f"cameras={cameras}",
                        f"train.seed={seed}",
                    ]
                    grid.append((run, [*kept, *extra]))
    return grid


def evaluation_grid(cfg: DictConfig, overrides: Sequence[str] = ()) -> list[Artifact]:
    """The evaluate artifacts of every rung x backbone x camera set x seed the fit-laws config asks for."""
    return [artifact_for("evaluate", run, run_overrides) for run, run_overrides in study_grid(cfg, overrides)]


def _fit_laws_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    subset = {k: v for k, v in to_container(cfg.fit_laws).items() if k != "input"}
    if cfg.fit_laws.input:
        path = Path(cfg.fit_laws.input).resolve()
        return path.stem, {"input_sha1": file_fingerprint(path), **subset}, []
    grid = evaluation_grid(cfg, current_overrides())
    done = [a for a in grid if a.complete]
    if not done:
        raise UserError(
            f"no finished evaluate artifact for this config's ladder ({len(grid)} runs expected; first: "
            f"{grid[0].build_command if grid else 'none'}); train and evaluate the rungs, or pass your "
            "metrics as a CSV with input=path.csv (columns hours,value[,metric,scenario,backbone,cameras,"
            "seed], e.g. examples/fit_laws_ladder.csv)"
        )
    # the key follows exactly which evaluations exist: a new rung evaluated gives a new fit
    return f"{cfg.run_name}-study", {"evaluations": sorted((a.name, a.key) for a in done), **subset}, []


#: train settings that change how fast a run goes, not what it computes (kept out of its key)
TRAIN_RUNTIME_KEYS = (
    "checkpoint_every",
    "log_every",
    "workers",
    "prefetch",
    "threads",
    "device",
    "fault_at_step",
    "step_delay_s",
    "progress",
    "frame_cache",
    "frame_cache_max_gb",
    "cache_workers",
)


def train_image_size(cfg: DictConfig) -> list[int] | None:
    """[width, height] the model sees, or None for the frames' own size."""
    w, h = cfg.train.image_width, cfg.train.image_height
    if (w is None) != (h is None):
        raise UserError("train.image_width and train.image_height: give both or neither")
    return None if w is None else [int(w), int(h)]


def _frame_cache_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    subset = {"size": train_image_size(cfg), "cameras": list(cfg.cameras.views)}
    return f"{cfg.run_name}-{cfg.cameras.name}", subset, ["validate"]


def train_run_name(cfg: DictConfig) -> str:
    return f"{cfg.run_name}-{cfg.dataset.name}-{cfg.backbone.name}-{cfg.cameras.name}-s{cfg.train.seed}"


def _train_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    if not cfg.dataset.name:
        raise UserError(
            "train and evaluate need a rung of the ladder: add dataset=<name>, e.g. dataset=16h "
            "(names: configs/dataset/, sizes from ladder.min_hours to ladder.max_hours)"
        )
    train = {k: v for k, v in to_container(cfg.train).items() if k not in TRAIN_RUNTIME_KEYS}
    subset = {
        "dataset": str(cfg.dataset.name),
        "backbone": str(cfg.backbone.name),
        "cameras": list(cfg.cameras.views),
        "model": to_container(cfg.model),
        "train": train,
        "size": train_image_size(cfg),
    }
    return train_run_name(cfg), subset, ["make-splits", "label"]


def _evaluate_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    name, _subset, _up = _train_identity(cfg)
    return name, to_container(cfg.evaluate), ["train"]


def _closed_loop_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    name, _subset, _up = _train_identity(cfg)
    # the batch only changes how fast the loop runs; the camera rig changes what the model sees
    loop = {k: v for k, v in to_container(cfg.closed_loop).items() if k != "batch"}
    if loop.get("sim") != "highway_env":  # highway-env's settings do not change a sim=world run
        loop.pop("highway_env", None)
    return name, {"closed_loop": loop, "camera": to_container(cfg.camera)}, ["train"]


def _plan_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    p = to_container(cfg.plan)
    p["min_hours"] = float(cfg.ladder.min_hours if p["min_hours"] is None else p["min_hours"])
    p["max_hours"] = float(cfg.ladder.max_hours if p["max_hours"] is None else p["max_hours"])
    return f"{p['min_hours']:g}h-{p['max_hours']:g}h", p, []


def _report_identity(cfg: DictConfig) -> tuple[str, Any, Sequence[str]]:
    from e2e_scale import study

    found = study.find(cfg, current_overrides())
    found.require("report")  # one line naming the command of the first missing data stage or fit-laws
    # keyed by exactly which artifacts exist: a new evaluate or closed-loop run gives a new report
    return f"{cfg.run_name}-study", {"report": to_container(cfg.report), "artifacts": found.keys()}, []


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
        StageSpec(
            "label",
            "action labels (lane keep/change, turn) from vector maps",
            module="e2e_scale.stages.label",
            issue=4,
            identity=_label_identity,
        ),
        StageSpec(
            "make-splits",
            "cumulative, nested training splits in powers of two",
            module="e2e_scale.stages.make_splits",
            issue=3,
            identity=_make_splits_identity,
        ),
        StageSpec(
            "frame-cache",
            "decode the camera frames once into a resized uint8 cache (train builds it when it pays)",
            module="e2e_scale.stages.frame_cache",
            issue=5,
            identity=_frame_cache_identity,
        ),
        StageSpec(
            "train",
            "train the trajectory model on one rung of the ladder",
            module="e2e_scale.stages.train",
            issue=5,
            identity=_train_identity,
        ),
        StageSpec(
            "evaluate",
            "ADE, FDE and MR@2m per action type and ODD class on val and test",
            module="e2e_scale.stages.evaluate",
            issue=5,
            identity=_evaluate_identity,
        ),
        StageSpec(
            "train-evaluate",
            "train then evaluate one run (resuming its checkpoint): the job of a `-m` sweep",
            module="e2e_scale.stages.train_evaluate",
            issue=8,
            produces_artifact=False,
        ),
        StageSpec(
            "plan",
            "sample-steps and GPU-hours of a ladder under three epoch schedules",
            module="e2e_scale.stages.plan",
            issue=5,
            identity=_plan_identity,
        ),
        StageSpec(
            "fit-laws",
            "fit the M1-M4 scaling laws and write the paper's tables and figures",
            module="e2e_scale.stages.fit_laws",
            issue=6,
            identity=_fit_laws_identity,
        ),
        StageSpec(
            "closed-loop",
            "drive the model in a simulator loop and report MDBF",
            module="e2e_scale.stages.closed_loop",
            issue=7,
            identity=_closed_loop_identity,
        ),
        StageSpec(
            "report",
            "the study's report: every table and figure in the paper's order, report.md and report.html",
            module="e2e_scale.stages.report",
            issue=8,
            schema_version=2,  # 2: the report opens with the protocol table (issue 13.9)
            identity=_report_identity,
        ),
        StageSpec(
            "pipeline",
            "the whole study, generate to report, stage by stage through the artifact store",
            module="e2e_scale.stages.pipeline",
            issue=8,
            produces_artifact=False,
        ),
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
