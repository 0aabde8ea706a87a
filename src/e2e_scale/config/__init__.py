"""Structured config schema: every key the YAML files may set, so a typo fails at start-up. The sections
live in :mod:`.data` (the data stages) and :mod:`.study` (the study stages); :class:`Config` joins them."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from e2e_scale.config.data import (
    CameraConfig,
    ConvertFramesConfig,
    DatasetConfig,
    FramesConfig,
    GenerateConfig,
    ImporterConfig,
    LabelConfig,
    LadderConfig,
    PathsConfig,
    SplitConfig,
    ValidateConfig,
    WorldConfig,
)
from e2e_scale.config.study import (
    BackboneConfig,
    CamerasConfig,
    ClosedLoopConfig,
    EvaluateConfig,
    FitLawsConfig,
    HeldOutFramesConfig,
    ModelConfig,
    PipelineConfig,
    PlanConfig,
    PlanDataConfig,
    ReportConfig,
    TrainConfig,
)
from e2e_scale.fields import setting
from e2e_scale.importers import FORMATS
from e2e_scale.sim.backends import SIMS


def config_dir() -> Path:
    """The YAML configs: ``$E2E_SCALE_CONFIG_DIR``; else the checkout's top-level ``configs/`` (this module
    under ``<checkout>/src/e2e_scale``: a source tree on the path, an editable install); else the package's
    own ``e2e_scale/configs``, where a wheel carries them (pyproject.toml maps the folder there)."""
    if os.environ.get("E2E_SCALE_CONFIG_DIR"):
        return Path(os.environ["E2E_SCALE_CONFIG_DIR"])
    package = Path(__file__).resolve().parent.parent
    checkout = package.parent.parent / "configs"
    if package.parent.name == "src" and (checkout / "common.yaml").is_file():
        return checkout
    return Path(str(resources.files("e2e_scale") / "configs"))


CONFIG_DIR = config_dir()


@dataclass
class Config:
    stage: str = setting("status", "", "the stage this config runs (each stage's primary config sets it)")
    run_name: str = setting(
        "demo", "", "name of the run, the prefix of artifact folders (set by the profile)"
    )
    source: str | None = setting(
        None,
        "",
        "your data: a log folder (format=native) or a dataset folder to import (format=...); null: this "
        "config's generate artifact",
    )
    format: Any = None  # the import format's node (format=<name>: a plug-in of importers.FORMATS)
    seeds: list[int] | None = setting(
        None,
        "",
        "training seeds of the study, e.g. [0,1,2]: each rung trained once per seed; null: train.seed",
    )
    study_run: int | None = setting(
        None,
        "index",
        "train-evaluate: run i of the study's grid (registry.study_grid; make sweep); null: this "
        "config's run",
    )
    shards: int | None = setting(
        None,
        "parts",
        "generate/validate/label as N parts, one per job (-m shard='range(N)'); then once without shard= "
        "to merge",
    )
    shard: int | None = setting(
        None, "index", "the part this job builds, 0..shards-1; null with shards set: merge the finished parts"
    )
    force: bool = setting(False, "", "true: rebuild this stage's artifact even when it is finished")
    log_level: str = setting("INFO", "", "DEBUG | INFO | WARNING")
    paths: PathsConfig = setting(PathsConfig, "", "")
    world: WorldConfig = setting(
        WorldConfig,
        "",
        "The synthetic driving world written by `e2e-scale generate` (the embedded default data source).",
    )
    camera: CameraConfig = setting(
        CameraConfig, "", "The camera rig of the synthetic world (written to cameras.parquet for every log)."
    )
    generate: GenerateConfig = setting(GenerateConfig, "", "")
    importer: ImporterConfig = setting(
        ImporterConfig,
        "",
        "`e2e-scale import`: the format's own settings are under format.* (format=<name>, "
        "src/e2e_scale/importers/).",
    )
    frames: FramesConfig = field(default_factory=FramesConfig)
    convert_frames: ConvertFramesConfig = setting(
        ConvertFramesConfig,
        "",
        "`e2e-scale convert-frames`: the log folder with its frames in another layout (frames.shard_mb "
        "sizes shards).",
    )
    validate: ValidateConfig = setting(ValidateConfig, "", "")
    split: SplitConfig = setting(
        SplitConfig,
        "",
        "`e2e-scale split`: geofenced, ODD-balanced train/val/test split on H3 cells (paper §3.1-3.2, "
        "appendix).",
    )
    ladder: LadderConfig = setting(
        LadderConfig,
        "",
        "`e2e-scale make-splits`: the cumulative training ladder drawn from the train split (paper §3.1).",
    )
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    label: LabelConfig = setting(
        LabelConfig,
        "",
        "`e2e-scale label`: action labels from vector maps and the ego's own future path (paper §3.3, "
        "appendix).",
    )
    fit_laws: FitLawsConfig = setting(
        FitLawsConfig,
        "",
        "`e2e-scale fit-laws`: scaling laws M1-M4 and the paper's analyses (§5.2, §6.2, appendices C-E).",
    )
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    cameras: CamerasConfig = field(default_factory=CamerasConfig)
    model: ModelConfig = setting(
        ModelConfig,
        "",
        "The trajectory model's prediction module (paper §4.2); the backbone and cameras are groups of "
        "their own.",
    )
    train: TrainConfig = setting(
        TrainConfig,
        "",
        "`e2e-scale train`: Adam, cosine to 0, linearly decreasing epochs (paper §5.1, appendix "
        '"Hyperparameters").',
    )
    held_out_frames: HeldOutFramesConfig = setting(
        HeldOutFramesConfig,
        "",
        "`e2e-scale held-out-frames`: the synthetic world's val/test sessions rendered densely for evaluate.",
    )
    evaluate: EvaluateConfig = setting(
        EvaluateConfig, "", "`e2e-scale evaluate`: open-loop ADE, FDE and MR of a trained run (paper §5)."
    )
    plan: PlanConfig = setting(
        PlanConfig,
        "",
        "`e2e-scale plan`: sample-steps and GPU-hours of a ladder under three schedules (paper Figure 3).",
    )
    plan_data: PlanDataConfig = setting(
        PlanDataConfig,
        "",
        "`e2e-scale plan-data`: hours to drive for per-action FDE targets, at the natural mix and "
        "curated by cluster (docs/plan-data.md).",
    )
    closed_loop: ClosedLoopConfig = setting(
        ClosedLoopConfig,
        "",
        "`e2e-scale closed-loop`: drive the trained model in a simulator loop and report MDBF (paper §6.3).",
    )
    report: ReportConfig = setting(
        ReportConfig,
        "",
        "`e2e-scale report`: the study's report.md / report.html (every stage's tables and figures, "
        "the paper's order).",
    )
    pipeline: PipelineConfig = setting(
        PipelineConfig,
        "",
        "`e2e-scale pipeline`: which optional steps the whole study runs (the grid is "
        "fit_laws.backbones x camera_sets x seeds).",
    )


def register_schema() -> None:
    """Register the schema under the name the YAML defaults lists use (`- schema`), and every option of
    the plug-in groups (``format``, ``closed_loop/sim``: this package's and the entry points')."""
    ConfigStore.instance().store(name="schema", node=Config)
    FORMATS.nodes()
    SIMS.nodes()


def to_container(node: DictConfig | object) -> object:
    """A plain, resolved Python container of a config node (for hashing and JSON)."""
    if isinstance(node, DictConfig) or OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True)  # type: ignore[arg-type]
    return node


register_schema()
