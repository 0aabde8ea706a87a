"""Structured config schema: every key the YAML files may set, so a typo fails at start-up."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from e2e_scale.importers import FORMATS
from e2e_scale.labeling.params import LabelParams
from e2e_scale.laws.settings import ProtocolSettings
from e2e_scale.sim.backends import SIMS
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.diagnosis import DiagnosisSettings
from e2e_scale.sim.vehicle import VehicleParams

#: The YAML configs: inside the package (a wheel carries them); E2E_SCALE_CONFIG_DIR points elsewhere.
CONFIG_DIR = Path(os.environ.get("E2E_SCALE_CONFIG_DIR", Path(__file__).resolve().parent / "configs"))


@dataclass
class PathsConfig:
    root: str = "outputs"


@dataclass
class WorldConfig:
    seed: int = 0
    hours: float = 18.0
    regions: int = 24
    hub_regions: int = 3
    hub_share: float = 0.45
    session_min_minutes: float = 3.0
    session_max_minutes: float = 9.0
    state_rate_hz: float = 10.0
    year: int = 2024
    road_type_mix: dict[str, float] = field(
        default_factory=lambda: {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04}
    )
    daylight_mix: dict[str, float] = field(
        default_factory=lambda: {"day": 0.84, "night": 0.09, "twilight": 0.07}
    )
    surface_mix: dict[str, float] = field(default_factory=lambda: {"dry": 0.70, "wet": 0.25, "snow": 0.05})
    turn_probability: float = 0.45
    lane_changes_per_km: float = 0.8
    lateral_noise_m: float = 0.15
    speed_noise: float = 0.06
    ring_scale: float = 1.0
    hub_grid_nodes: int = 7


@dataclass
class CameraConfig:
    names: list[str] = field(default_factory=lambda: ["front", "left", "right"])
    width: int = 128
    height: int = 48
    hfov_deg: float = 100.0
    side_yaw_deg: float = 70.0
    mount_height_m: float = 1.5
    mount_forward_m: float = 1.0
    stride: int = 50
    jpeg_quality: int = 90


@dataclass
class GenerateConfig:
    workers: int = 2
    contact_sheet_frames: int = 12
    contact_sheet_width: int = 367
    recovery: bool = False
    recovery_share: float = 0.1
    recovery_clip_s: float = 8.0
    recovery_offset_m: float = 1.0
    recovery_heading_deg: float = 4.0
    recovery_settle_s: float = 3.0
    recovery_stride: int = 5


@dataclass
class ImporterConfig:
    workers: int = 2
    link_frames: bool = True
    on_error: str = "fail"


@dataclass
class FramesConfig:
    """How camera frames are stored (``frames=files|shards``, logs/framestore.py)."""

    layout: str = "files"
    shard_mb: float = 1024.0


@dataclass
class ConvertFramesConfig:
    to: str | None = None
    workers: int = 2


@dataclass
class ValidateConfig:
    max_speed_mps: float = 90.0
    max_jump_slack_m: float = 5.0
    decode_frames: bool = True
    workers: int = 2
    nominal_rate_hz: float = 10.0
    rate_tolerance: float = 0.05
    max_position_error_m: float = 5.0
    position_error_share: float = 0.05
    max_successor_gap_m: float = 2.0
    max_neighbour_angle_deg: float = 90.0


def _paper_odd_targets() -> dict[str, dict[str, float]]:
    """The paper's ODD target mix (§3.2), shares of driving time."""
    return {
        "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
        "surface": {"dry": 0.70, "wet": 0.25, "snow": 0.05},
    }


@dataclass
class SplitConfig:
    resolution: int = 11
    max_gap_m: float = 5.0
    buffer_rings: int = 0
    ratios: dict[str, float] = field(default_factory=lambda: {"train": 0.96, "val": 0.02, "test": 0.02})
    odd_targets: dict[str, dict[str, float]] = field(default_factory=_paper_odd_targets)
    odd_weight: float = 1.0
    pool_share: float = 0.5
    oversize: float = 0.5
    restarts: int = 100
    seed: int = 0
    workers: int = 2
    map_stride: int = 20
    share_tolerance: float = 0.5
    allow_degenerate: bool = False


@dataclass
class CuratedRungConfig:
    scenario: str = "turning"
    rung: str = "4h"


@dataclass
class LadderConfig:
    min_hours: float = 16.0
    max_hours: float = 8192.0
    granularity: str = "cluster"
    segment_minutes: float = 5.0
    candidates: int = 64
    restarts: int = 20
    seed: int = 0
    tolerance: float = 0.01
    curated: list[CuratedRungConfig] = field(default_factory=list)


@dataclass
class DatasetConfig:
    name: str | None = None
    hours: float | None = None


@dataclass
class LabelConfig(LabelParams):
    """The label section: the labeler's own parameters (their defaults live in LabelParams) plus the
    stage's keys (turn-angle quality check, processes)."""

    turn_angle_tolerance_deg: float = 10.0
    turn_angle_bin_deg: float = 15.0
    state_rate_hz: float = 10.0
    heading_check_window_m: float = 30.0
    heading_check_large_deg: float = 45.0
    heading_check_small_deg: float = 15.0
    graph_cache: bool = True
    workers: int = 2


@dataclass
class FitLawsConfig(ProtocolSettings):
    """The protocol's keys come from the library's :class:`ProtocolSettings` (bootstrap: ``BootstrapSpec``);
    these are the stage's own: where the points come from and what to write."""

    input: str | None = None
    backbones: list[str] | None = None
    camera_sets: list[str] | None = None
    seeds: list[int] | None = None
    max_hours_by_cameras: dict[str, float] = field(default_factory=dict)
    backbones_by_cameras: dict[str, list[str]] = field(default_factory=dict)
    split: str = "test"
    figures: bool = True


@dataclass
class BackboneConfig:
    name: str = "rn18"


@dataclass
class CamerasConfig:
    name: str = "front"
    views: list[str] = field(default_factory=lambda: ["front"])


@dataclass
class ModelConfig:
    token_dim: int = 512
    heads: int = 8
    planner_width: int = 1024
    planner_layers: int = 2
    distance_bins_m: list[float] = field(
        default_factory=lambda: [0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0]
    )
    output_scale_m: float = 10.0
    prior: str = "none"


@dataclass
class AugmentConfig:
    enabled: bool = False
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    blur_probability: float = 0.2
    blur_sigma: float = 1.0


@dataclass
class TrainConfig:
    seed: int = 0
    base_epochs: float = 2.0
    batch_size: int = 64
    micro_batch: int | None = None
    base_lr: float = 0.001
    base_batch: int = 1024
    precision: str = "fp32"  # fp32 | bf16 | auto (training.precision.resolve_precision)
    memory_format: str = "contiguous"  # contiguous | channels_last | auto (resolve_memory_format)
    image_width: int | None = None
    image_height: int | None = None
    frame_cache: str = "auto"
    frame_cache_budget_gb: str = "auto"  # a size [GB] or auto (training.frames.decide_cache)
    decode: str = "auto"  # auto | cpu | gpu (training.decode.resolve_decode)
    cache_workers: int = 2
    checkpoint_every: int = 200
    log_every: int = 1
    workers: int = 0
    prefetch: int = 2
    threads: int | None = None
    device: str = "auto"
    max_steps: int | None = None
    min_steps: int = 0
    warmup_steps: int = 0
    min_epochs: float = 0.0
    fault_at_step: int | None = None
    step_delay_s: float = 0.0
    progress: bool = True
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass
class IntervalConfig:
    """Bootstrap interval of every open-loop metric (``training.intervals``)."""

    level: float = 0.95
    replicates: int = 1000
    block_s: float = 30.0
    seed: int = 0


@dataclass
class HeldOutFramesConfig:
    stride: dict[str, int | None] = field(default_factory=lambda: {"val": 10, "test": 10})
    workers: int = 2


@dataclass
class EvaluateConfig:
    splits: list[str] = field(default_factory=lambda: ["val", "test"])
    batch_size: int = 128
    miss_threshold_m: float = 2.0
    figure_samples: int = 8
    interval: IntervalConfig = field(default_factory=IntervalConfig)


@dataclass
class PlanConfig:
    min_hours: float | None = 16.0
    max_hours: float | None = 8192.0
    samples_per_s: float = 850.0
    gpus: int = 8
    frames_per_hour: float = 36000.0
    base_epochs: float = 2.0
    constant_epochs: float | None = None
    constant_compute_samples: float | None = None
    scale_table: str | None = None
    project_hours: float = 8192.0
    node_cores: int = 64


@dataclass
class ClosedLoopConfig:
    sim: Any = None  # the simulator's node (closed_loop/sim=<name>: a plug-in of sim/backends.py's SIMS)
    scenarios: list[str] = field(default_factory=lambda: ["motorway", "rural"])
    region: int = 0
    map_seed: int = 0
    ring_scale: float | None = None
    length_km: float = 4.0
    instances: int = 2
    speed_mps: float | None = None
    daylight: str = "day"
    surface: str = "dry"
    rate_hz: float = 10.0
    reset_ahead_m: float = 20.0
    max_time_factor: float = 3.0
    confidence: float = 0.95
    batch: int = 16
    rollout_steps: int = 40
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    controller: ControllerGains = field(default_factory=ControllerGains)
    diagnosis: DiagnosisSettings = field(default_factory=DiagnosisSettings)


@dataclass
class PlanCheckConfig:
    scenario: str = "turning"
    rung: str | None = None
    seeds: list[int] | None = None


@dataclass
class PlanDataConfig:
    targets: dict[str, Any] = field(
        default_factory=lambda: {
            "lane_keeping": None,
            "lane_change": -0.05,
            "lane_change_left": None,
            "lane_change_right": None,
            "turning": -0.05,
        }
    )
    group: str | None = None
    current_hours: float | None = None
    capacity: float | None = None
    on_unreachable: str = "error"
    laws_csv: str | None = None
    clusters_csv: str | None = None
    figure: bool = True
    check: PlanCheckConfig = field(default_factory=lambda: PlanCheckConfig())


@dataclass
class PipelineConfig:
    plan: bool = True
    closed_loop: bool = True
    plan_data: bool = False
    plan_check: bool = False
    report: bool = True
    budget_s: float | None = None
    budget_seeds: int = 1


@dataclass
class ReportConfig:
    html: bool = True
    sample_runs: int = 3
    dpi: int = 110
    protocol_why: dict[str, str] = field(default_factory=dict)


@dataclass
class Config:
    stage: str = "status"
    run_name: str = "demo"
    source: str | None = None
    format: Any = None  # the import format's node (format=<name>: a plug-in of importers.FORMATS)
    seeds: list[int] | None = None
    study_run: int | None = None
    shards: int | None = None
    shard: int | None = None
    force: bool = False
    log_level: str = "INFO"
    paths: PathsConfig = field(default_factory=PathsConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    generate: GenerateConfig = field(default_factory=GenerateConfig)
    importer: ImporterConfig = field(default_factory=ImporterConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    convert_frames: ConvertFramesConfig = field(default_factory=ConvertFramesConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    ladder: LadderConfig = field(default_factory=LadderConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    label: LabelConfig = field(default_factory=LabelConfig)
    fit_laws: FitLawsConfig = field(default_factory=FitLawsConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    cameras: CamerasConfig = field(default_factory=CamerasConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    held_out_frames: HeldOutFramesConfig = field(default_factory=HeldOutFramesConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    plan_data: PlanDataConfig = field(default_factory=PlanDataConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)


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
