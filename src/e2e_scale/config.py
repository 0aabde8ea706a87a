"""Structured config schema: every key the YAML files may set, so a typo fails at start-up."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

#: Where the YAML configs live; E2E_SCALE_CONFIG_DIR points elsewhere (e.g. an installed copy).
CONFIG_DIR = Path(os.environ.get("E2E_SCALE_CONFIG_DIR", Path(__file__).resolve().parents[2] / "configs"))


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


@dataclass
class ValidateConfig:
    max_speed_mps: float = 90.0
    max_jump_slack_m: float = 5.0
    decode_frames: bool = True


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


@dataclass
class LadderConfig:
    min_hours: float = 16.0
    max_hours: float = 8192.0
    granularity: str = "segment"
    segment_minutes: float = 5.0
    candidates: int = 64
    seed: int = 0
    tolerance: float = 0.01


@dataclass
class DatasetConfig:
    name: str | None = None
    hours: float | None = None


@dataclass
class FitLawsBootstrapConfig:
    replicates: int = 1000
    method: str = "pairs"
    level: float = 0.95
    seed: int = 0


@dataclass
class FitLawsConfig:
    input: str | None = None
    metric: str = "fde"
    estimators: list[str] = field(default_factory=lambda: ["M1", "M2", "M3", "M4"])
    selection_fit_rungs: int = 6
    selection_val_rungs: int = 2
    tie_tolerance: float = 0.1
    fallback_estimator: str = "M2"
    holdout_fit_rungs: int = 8
    improvements_pct: list[float] = field(default_factory=lambda: [1.0, 3.0, 5.0])
    extrapolation_base: str = "fitted"
    points_rungs: list[int] = field(default_factory=lambda: [5, 6, 7, 8])
    points_estimator: str = "M2"
    metrics: list[str] = field(default_factory=lambda: ["fde", "ade", "mr"])
    metrics_scenario: str = "all"
    metrics_estimator: str = "M2"
    baseline_backbone: str = "rn18"
    larger_backbone: str = "rn50"
    cameras_compare: list[int] = field(default_factory=lambda: [1, 3])
    cameras_rung_hours: float = 512.0
    figures: bool = True
    bootstrap: FitLawsBootstrapConfig = field(default_factory=FitLawsBootstrapConfig)


@dataclass
class Config:
    stage: str = "status"
    run_name: str = "demo"
    source: str | None = None
    force: bool = False
    log_level: str = "INFO"
    paths: PathsConfig = field(default_factory=PathsConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    generate: GenerateConfig = field(default_factory=GenerateConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    ladder: LadderConfig = field(default_factory=LadderConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    fit_laws: FitLawsConfig = field(default_factory=FitLawsConfig)


def register_schema() -> None:
    """Register the schema under the name the YAML defaults lists use (`- schema`)."""
    ConfigStore.instance().store(name="schema", node=Config)


def to_container(node: DictConfig | object) -> object:
    """A plain, resolved Python container of a config node (for hashing and JSON)."""
    if isinstance(node, DictConfig) or OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True)  # type: ignore[arg-type]
    return node


register_schema()
