"""Structured config schema: every key the YAML files may set, so a typo fails at start-up."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from e2e_scale.fields import setting
from e2e_scale.importers import FORMATS
from e2e_scale.labeling.params import LabelParams
from e2e_scale.laws.settings import ProtocolSettings
from e2e_scale.sim.backends import SIMS
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.diagnosis import DiagnosisSettings
from e2e_scale.sim.vehicle import VehicleParams


def config_dir() -> Path:
    """The YAML configs: ``$E2E_SCALE_CONFIG_DIR``; else the checkout's top-level ``configs/`` (this module
    under ``<checkout>/src/e2e_scale``: a source tree on the path, an editable install); else the package's
    own ``e2e_scale/configs``, where a wheel carries them (pyproject.toml maps the folder there)."""
    if os.environ.get("E2E_SCALE_CONFIG_DIR"):
        return Path(os.environ["E2E_SCALE_CONFIG_DIR"])
    package = Path(__file__).resolve().parent
    checkout = package.parent.parent / "configs"
    if package.parent.name == "src" and (checkout / "common.yaml").is_file():
        return checkout
    return Path(str(resources.files("e2e_scale") / "configs"))


CONFIG_DIR = config_dir()


@dataclass
class PathsConfig:
    root: str = setting(
        "${oc.env:E2E_SCALE_ROOT,outputs}", "folder", "artifact root; E2E_SCALE_ROOT overrides the default"
    )


@dataclass
class WorldConfig:
    seed: int = setting(0, "", "random seed: the same seed gives the same world, byte for byte in tables")
    hours: float = setting(18.0, "h", "total driving time to simulate")
    regions: int = setting(24, "", "number of regions (cities), at most the catalogue's 24, in 14 countries")
    hub_regions: int = setting(
        3, "", "regions whose central district is driven heavily: the large session clusters"
    )
    hub_share: float = setting(0.45, "fraction", "share of urban driving time spent in the hub districts")
    session_min_minutes: float = setting(3.0, "min", "shortest session")
    session_max_minutes: float = setting(9.0, "min", "longest session")
    state_rate_hz: float = setting(10.0, "Hz", "ego state rate")
    year: int = setting(2024, "", "calendar year of the session start times")
    road_type_mix: dict[str, float] = setting(
        {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        "fraction",
        "target share of driving time per road type, the paper's",
    )
    daylight_mix: dict[str, float] = setting(
        {"day": 0.84, "night": 0.09, "twilight": 0.07},
        "fraction",
        "target share of driving time by solar elevation class",
        keys={
            "day": "sun above the horizon",
            "night": "sun below -6 deg",
            "twilight": "sun between -6 and 0 deg (civil twilight)",
        },
    )
    surface_mix: dict[str, float] = setting(
        {"dry": 0.70, "wet": 0.25, "snow": 0.05},
        "fraction",
        "target share of sessions by road surface",
        keys={"snow": "snow or ice"},
    )
    turn_probability: float = setting(
        0.45, "probability", "chance of turning at an intersection that allows a turn"
    )
    lane_changes_per_km: float = setting(
        0.8, "1/km", "lane-change rate where a same-direction neighbour lane exists"
    )
    lateral_noise_m: float = setting(
        0.15, "m", "std of the driver's smooth lateral offset from the lane centre"
    )
    speed_noise: float = setting(0.06, "fraction", "std of the driver's smooth relative speed variation")
    ring_scale: float = setting(
        1.0, "factor", "size of the motorway and rural ring roads (1: 9-16 km and 6-10 km round)"
    )
    hub_grid_nodes: int = setting(7, "count", "nodes per side of a hub region's central street grid")


@dataclass
class CameraConfig:
    names: list[str] = setting(["front", "left", "right"], "", "cameras rendered, in this order")
    width: int = setting(128, "px", "image width; the paper used 734")
    height: int = setting(48, "px", "image height; the paper used 270")
    hfov_deg: float = setting(100.0, "deg", "horizontal field of view of each (wide-angle) camera")
    side_yaw_deg: float = setting(70.0, "deg", "yaw of the left/right cameras from straight ahead")
    mount_height_m: float = setting(1.5, "m", "camera height above the road")
    mount_forward_m: float = setting(1.0, "m", "camera position ahead of the ego reference point")
    stride: int = setting(50, "states", "keep every n-th 10 Hz ego state as a camera frame")
    jpeg_quality: int = setting(90, "0-100", "JPEG quality of written frames")


@dataclass
class GenerateConfig:
    workers: int = setting(2, "processes", "worker processes for map building, driving and rendering")
    contact_sheet_frames: int = setting(
        12, "frames", "sample front frames on the contact sheet (paper Figure 2)"
    )
    contact_sheet_width: int = setting(367, "px", "width of each contact-sheet frame")
    recovery: bool = setting(
        False, "", "add recovery clips: drives that start off the lane centre and steer back"
    )
    recovery_share: float = setting(0.1, "fraction", "recovery clips' share of the world's frame states")
    recovery_clip_s: float = setting(8.0, "s", "length of a recovery clip")
    recovery_offset_m: float = setting(
        1.0, "m", "largest lateral offset at a clip's start (drawn in 30-100 %, either side)"
    )
    recovery_heading_deg: float = setting(4.0, "deg", "largest heading error at a clip's start (either side)")
    recovery_settle_s: float = setting(3.0, "s", "time a clip takes back to the lane centre")
    recovery_stride: int = setting(5, "states", "a frame every n-th state in recovery clips")


@dataclass
class ImporterConfig:
    workers: int = setting(
        2, "processes", "processes converting units (files, scenarios, logs); does not change the output"
    )
    link_frames: bool = setting(
        True, "-", "hard-link source JPEGs into frames/ where the file system allows (false: copy)"
    )
    on_error: str = setting(
        "fail",
        "-",
        "fail | skip: a corrupt, truncated or unreadable unit stops the import, or is quarantined "
        "(counted by reason in the manifest, listed in quarantined.json) and the rest imported",
    )


@dataclass
class FramesConfig:
    """How camera frames are stored (``frames=files|shards``, logs/framestore.py)."""

    layout: str = "files"
    shard_mb: float = 1024.0


@dataclass
class ConvertFramesConfig:
    to: str | None = setting(
        None, "-", "files | shards: the study reads the log folder converted to this layout; null: as written"
    )
    workers: int = setting(
        2,
        "processes",
        "processes converting sessions, each writing its own shards; does not change the frames",
    )


@dataclass
class ValidateConfig:
    max_speed_mps: float = setting(
        90.0, "m/s", "fastest plausible vehicle speed; faster consecutive fixes are jumps"
    )
    max_jump_slack_m: float = setting(
        5.0, "m", "position noise allowed on top of max speed between two fixes"
    )
    decode_frames: bool = setting(True, "", "decode every JPEG (false: only check that each file exists)")
    workers: int = setting(
        2, "processes", "processes checking maps and sessions in parallel (does not change the output)"
    )
    nominal_rate_hz: float = setting(
        10.0, "Hz", "the format's ego-state rate; a session measured off it is quarantined"
    )
    rate_tolerance: float = setting(
        0.05, "fraction", "allowed relative deviation of a session's measured rate (1 / median step)"
    )
    max_position_error_m: float = setting(
        5.0, "m", "lat/lon on the frame's tangent plane against x/y, at the frame origin"
    )
    position_error_share: float = setting(
        0.05, "m/m", "more allowed per metre from the origin (a UTM map frame's grid turn and scale)"
    )
    max_successor_gap_m: float = setting(2.0, "m", "a lane's end to the start of each successor")
    max_neighbour_angle_deg: float = setting(
        90.0, "deg", "direction difference of a lane and its left/right neighbour (oncoming: ~180)"
    )


def _paper_odd_targets() -> dict[str, dict[str, float]]:
    """The paper's ODD target mix (§3.2), shares of driving time."""
    return {
        "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
        "surface": {"dry": 0.70, "wet": 0.25, "snow": 0.05},
    }


@dataclass
class SplitConfig:
    resolution: int = setting(
        11, "level", "H3 resolution of the geofence cells; 11: 24.91 m edge, the paper's"
    )
    max_gap_m: float = setting(
        5.0, "m", "consecutive fixes further apart get points interpolated this densely"
    )
    buffer_rings: int = setting(
        0, "rings", "also keep splits this many cell rings apart (0: no shared cell only)"
    )
    ratios: dict[str, float] = setting(
        {"train": 0.96, "val": 0.02, "test": 0.02},
        "fraction",
        "share of driving hours per split; must sum to 1",
    )
    odd_targets: dict[str, dict[str, float]] = setting(
        unit="fraction of driving time",
        help="target ODD mix of every split, the paper's",
        factory=_paper_odd_targets,
        keys={"daylight": "solar elevation class", "surface": "road surface; snow means snow or ice"},
        note='speed: 10 km/h bins of the ego speed ("0-10" ... "120-130", "130+") [fraction]. The paper '
        "balances speed too (§3.2) but prints no target, so when this key is left out the target is "
        "the pool's own speed mix (all usable sessions for the split, the train pool for the ladder); "
        "give shares per bin here to impose one.",
    )
    odd_weight: float = setting(
        1.0, "factor", "weight of the mean ODD TV distance against the relative hour error"
    )
    pool_share: float = setting(
        0.5, "fraction", "each step draws a cluster from this smallest share of the remaining"
    )
    oversize: float = setting(
        0.5, "fraction", "a cluster above (1 + this) x a split's target hours never goes there"
    )
    restarts: int = setting(100, "count", "randomised allocation passes; the best objective wins (~450/s)")
    seed: int = setting(0, "", "random seed of the allocation passes")
    workers: int = setting(
        2, "processes", "processes converting lat/lon to cells (does not change the output)"
    )
    map_stride: int = setting(20, "states", "plot every n-th fix on the map figure")
    share_tolerance: float = setting(
        0.5,
        "fraction",
        "a split short of its target share by more than this of it stops the split (unless allow_degenerate)",
    )
    allow_degenerate: bool = setting(
        False,
        "bool",
        "publish a split whose largest cluster outgrows the train share or whose splits miss their "
        "targets, with a WARNING",
    )
    cut_giant: bool = setting(
        False,
        "bool",
        "a cluster above the train share (one city's fleet): drop the states inside its busiest cells "
        "until it fits; they join no split, the hours lost are stated (docs/importers.md)",
    )
    cut_max_loss: float = setting(
        0.25, "fraction", "split.cut_giant gives up where the dropped cells would hold more than this share of all hours"
    )


@dataclass
class CuratedRungConfig:
    scenario: str = setting("turning", "name", "action type the rung's clusters are richest in")
    rung: str = setting("4h", "name", "natural rung whose hours the curated rung matches")


@dataclass
class LadderConfig:
    min_hours: float = setting(16.0, "h", "smallest training split")
    max_hours: float = setting(8192.0, "h", "largest training split; max/min must be a power of two")
    granularity: str = setting(
        "cluster",
        "",
        "cluster: whole session clusters, the paper's growth (split.pool_share, odd_weight, oversize) "
        "| segment: contiguous pieces of sessions | session: whole sessions",
    )
    segment_minutes: float = setting(
        5.0, "min", "segment length when granularity=segment (last piece of a session shorter)"
    )
    candidates: int = setting(
        64, "count", "segment/session: units compared for ODD fit at each selection step"
    )
    restarts: int = setting(20, "count", "cluster: randomised growth passes; the best sum of rung fits wins")
    seed: int = setting(0, "", "random seed of the selection order / growth passes")
    tolerance: float = setting(
        0.01,
        "fraction",
        "relative gap between a rung's hours and its size: segment/session fail beyond it; cluster "
        "holds it where clusters allow and states the achieved size otherwise",
    )
    curated: list[CuratedRungConfig] = setting(
        [],
        "list",
        "extra rungs of whole train clusters richest in an action, each [{scenario: turning, rung: 4h}]: "
        "publishes rung 4h-turning of the 4h rung's hours (plan-data's held-out test; dataset.name=4h-turning "
        "adds its own)",
    )


@dataclass
class DatasetConfig:
    name: str | None = None
    hours: float | None = None


@dataclass
class LabelConfig(LabelParams):
    """The label section: the labeler's own parameters (their defaults live in LabelParams) plus the
    stage's keys (turn-angle quality check, processes)."""

    turn_angle_tolerance_deg: float = setting(10.0, "deg", "local and global turn angles within this match")
    turn_angle_bin_deg: float = setting(15.0, "deg", "angle bins of the turn-alignment table and figure")
    state_rate_hz: float = setting(
        10.0, "Hz", "ego states labelled per second of session, besides every camera frame's state"
    )
    heading_check_window_m: float = setting(
        30.0, "m", "map-free check: heading changes measured over this much driving"
    )
    heading_check_large_deg: float = setting(
        45.0, "deg", "... a change this large is a heading event a turn label should see"
    )
    heading_check_small_deg: float = setting(
        15.0, "deg", "... a labelled turn changing the heading less than this is suspect"
    )
    graph_cache: bool = setting(
        True, "bool", "keep each map's lane graph under <paths.root>/cache/lane_graphs by file hash"
    )
    workers: int = setting(
        2, "processes", "processes labelling maps in parallel (does not change the output)"
    )


@dataclass
class FitLawsConfig(ProtocolSettings):
    """The protocol's keys come from the library's :class:`ProtocolSettings` (bootstrap: ``BootstrapSpec``);
    these are the stage's own: where the points come from and what to write."""

    input: str | None = setting(
        None,
        "",
        "CSV of metrics (hours,value[,metric,scenario,backbone,cameras,seed]); null: evaluate artifacts",
    )
    backbones: list[str] | None = setting(
        None, "names", "evaluate runs to fit without input: backbones; null: this config's"
    )
    camera_sets: list[str] | None = setting(
        None, "names, e.g. front, three", "... camera sets; null: this config's"
    )
    seeds: list[int] | None = setting(
        "${oc.select:seeds,null}",
        "ints",
        "... training seeds; the top-level seeds= by default; null: this config's train.seed",
    )
    max_hours_by_cameras: dict[str, float] = setting(
        unit="h",
        help="largest rung per camera set, e.g. {three: 1024} (the paper stops 3 cameras there); absent: "
        "the ladder's",
        factory=dict,
    )
    backbones_by_cameras: dict[str, list[str]] = setting(
        unit="names",
        help="backbones trained with a camera set, e.g. {three: [rn18]} (the paper's 3 cameras: RN18 only); "
        "absent: every backbone",
        factory=dict,
    )
    split: str = setting(
        "test", "val|test", "evaluation split whose metrics are fitted (the geographically disjoint one)"
    )
    figures: bool = setting(True, "", "write the PNG figures (false: tables and report only)")


@dataclass
class BackboneConfig:
    name: str = "rn18"


@dataclass
class CamerasConfig:
    name: str = "front"
    views: list[str] = field(default_factory=lambda: ["front"])


@dataclass
class ModelConfig:
    token_dim: int = setting(512, "features", "width of image/action/kinematic tokens and attention")
    heads: int = setting(8, "count", "attention heads of every cross-attention layer")
    planner_width: int = setting(
        1024, "features", "hidden width of MLP_action, MLP_kin, MLP_traj; the paper tried 256-1024"
    )
    planner_layers: int = setting(
        2, "count", "hidden layers of MLP_action and MLP_kin (MLP_traj has one more)"
    )
    distance_bins_m: list[float] = setting(
        [0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0],
        "m",
        "lower edges of the action-distance one-hot bins",
    )
    output_scale_m: float = setting(10.0, "m", "the trajectory head's outputs are multiplied by this")
    prior: str = setting(
        "none",
        "-",
        "none: waypoints regressed directly (the paper) | constant_velocity: the head predicts offsets "
        "from straight-ahead-at-current-speed",
    )


@dataclass
class AugmentConfig:
    enabled: bool = setting(False, "", "colour jitter and blur on training images")
    brightness: float = setting(0.2, "fraction", "brightness factor range 1 +- this")
    contrast: float = setting(0.2, "fraction", "contrast factor range 1 +- this")
    saturation: float = setting(0.2, "fraction", "saturation factor range 1 +- this")
    blur_probability: float = setting(0.2, "fraction", "share of images blurred")
    blur_sigma: float = setting(1.0, "px", "Gaussian blur sigma")


@dataclass
class TrainConfig:
    seed: int = setting(0, "", "seed of the weights' init, the batch order and augmentation")
    base_epochs: float = setting(
        2.0, "", "m of the schedule: a 2^k h rung trains m*(1+l-k) epochs, l = log2(ladder.max_hours)"
    )
    batch_size: int = setting(64, "samples", "effective batch over all processes")
    micro_batch: int | None = setting(
        None, "samples", "forward/backward chunk per process (gradient accumulation); null: whole share"
    )
    base_lr: float = setting(0.001, "", "learning rate at base_batch; lr = base_lr * batch_size / base_batch")
    base_batch: int = setting(1024, "samples", "batch size base_lr refers to")
    precision: str = setting(
        "fp32",
        "-",
        "fp32 (the paper's) | bf16 (autocast) | auto (the faster of the two on this machine, probed "
        "once and cached under <paths.root>/.probes; CUDA: bf16 if supported)",
    )
    memory_format: str = setting(
        "contiguous",
        "-",
        "contiguous | channels_last | auto (the faster on this machine, from the precision probe): the "
        "encoder's layout, a speed choice outside the key",
    )
    image_width: int | None = setting(None, "px", "training image width; null: the frames' own")
    image_height: int | None = setting(None, "px", "training image height; null: the frames' own")
    frame_cache: str = setting(
        "auto",
        "",
        "auto | true | false: decode frames once into a resized uint8 cache artifact; auto: where it "
        "fits the budget",
    )
    frame_cache_budget_gb: str = setting(
        "auto",
        "GB",
        "the cache's budget; auto: min(half the free disk at paths.root, half the RAM), so the page "
        "cache holds it",
    )
    decode: str = setting(
        "auto",
        "",
        "auto | cpu | gpu: where JPEGs are decoded without the cache; cpu: cv2 in the workers, gpu: "
        "batched on the device (auto: gpu on CUDA)",
    )
    cache_workers: int = setting(2, "threads", "threads decoding JPEGs into the cache")
    checkpoint_every: int = setting(200, "steps", "checkpoint interval (and at the end)")
    log_every: int = setting(1, "steps", "step-log interval")
    workers: int = setting(0, "processes", "DataLoader worker processes; 0 with the cache on 2 cores")
    prefetch: int = setting(2, "batches", "batches each worker loads ahead")
    threads: int | None = setting(
        None, "threads", "torch threads per process; null: cores / processes - workers"
    )
    device: str = setting("auto", "", "auto (cuda if present) | cpu | cuda")
    max_steps: int | None = setting(
        None, "steps", "cap on the schedule's total steps; null: the full schedule"
    )
    min_steps: int = setting(
        0, "steps", "floor on a rung's optimiser steps (more epochs for small rungs); 0: the paper's schedule"
    )
    warmup_steps: int = setting(
        0,
        "steps",
        "linear learning-rate ramp from ~0 over the first steps, under the cosine (the paper: none)",
    )
    min_epochs: float = setting(
        0.0,
        "epochs",
        "floor on a rung's epochs, after the schedule (the paper: none): the top rung's 2 epochs can "
        "stop a small-step run short",
    )
    fault_at_step: int | None = setting(
        None, "step", "testing only: SIGKILL the process when this step begins"
    )
    step_delay_s: float = setting(
        0.0, "s", "testing only: sleep before each step, to catch a run mid-way (sweep tests)"
    )
    progress: bool = setting(True, "", "tqdm progress bar")
    augment: AugmentConfig = setting(AugmentConfig, "", "")


@dataclass
class IntervalConfig:
    """Bootstrap interval of every open-loop metric (``training.intervals``)."""

    level: float = setting(0.95, "fraction", "confidence level of the percentile interval")
    replicates: int = setting(1000, "count", "bootstrap replicates; fit-laws draws from them")
    block_s: float = setting(
        30.0,
        "s",
        "resampling unit: contiguous stretches of one session this long (nearby frames are "
        "correlated); 0: single frames",
    )
    seed: int = setting(0, "int", "random seed of the draws; the same for every rung, so rungs stay paired")


@dataclass
class HeldOutFramesConfig:
    stride: dict[str, int | None] = setting(
        {"val": 10, "test": 10},
        "states",
        "a frame every n-th 10 Hz state of each held-out split's sessions (training keeps "
        "camera.stride); null: evaluate that split on the log's own frames",
        keys={"val": "every 1 s [states]", "test": "every 1 s [states]"},
    )
    workers: int = setting(2, "processes", "rendering processes")


@dataclass
class EvaluateConfig:
    splits: list[str] = setting(["val", "test"], "", "splits of make-splits to evaluate on")
    batch_size: int = setting(128, "samples", "inference batch")
    miss_threshold_m: float = setting(2.0, "m", "MR counts endpoints further than this from the truth")
    figure_samples: int = setting(8, "count", "frames drawn in the predicted-vs-true figure")
    interval: IntervalConfig = setting(
        IntervalConfig,
        "",
        "bootstrap interval of every ADE/FDE/MR (and its replicates, which fit-laws resamples)",
    )


@dataclass
class PlanConfig:
    min_hours: float | None = setting(16.0, "h", "smallest rung (the paper's); null: ladder.min_hours")
    max_hours: float | None = setting(8192.0, "h", "largest rung (the paper's); null: ladder.max_hours")
    samples_per_s: float = setting(
        850.0, "samples/s", "measured training throughput per GPU; ~850 is the paper's A100"
    )
    gpus: int = setting(8, "count", "GPUs per run, for wall-clock hours")
    frames_per_hour: float = setting(
        36000.0, "samples/h", "training samples per hour of driving; 10 Hz = 36,000"
    )
    base_epochs: float = setting(2.0, "", "m of the linearly decreasing schedule")
    constant_epochs: float | None = setting(
        None, "", "epochs of the constant-epochs schedule; null: the smallest rung's linear epochs"
    )
    constant_compute_samples: float | None = setting(
        None, "", "sample-steps of the constant-compute schedule; null: the largest rung's"
    )
    scale_table: str | None = setting(
        None,
        "path",
        "JSON of benchmarks/scale.py --out to project the data stages from; null: the shipped "
        "10/100/1,000 h measurement (logs/scale_measured.json)",
    )
    project_hours: float = setting(8192.0, "h", "world size the data stages' cost is projected to")
    node_cores: int = setting(64, "cores", "cores of the node the projection runs the per-session stages on")


@dataclass
class ClosedLoopConfig:
    sim: Any = None  # the simulator's node (closed_loop/sim=<name>: a plug-in of sim/backends.py's SIMS)
    scenarios: list[str] = setting(
        ["motorway", "rural"],
        "",
        "closed_loop/sim=world: motorway, rural (lane keeping on the rings), urban (grid, turns)",
    )
    region: int = setting(0, "index", "region of the synthetic world whose maps are driven")
    map_seed: int = setting(0, "-", "seed of the region's road network")
    ring_scale: float | None = setting(
        None,
        "factor",
        "size of the ring roads (1: the generator's full size); null: the world's (world.ring_scale), "
        "so the curves are the training data's",
    )
    length_km: float = setting(4.0, "km", "distance each instance drives")
    instances: int = setting(2, "count", "drives per scenario, spread over the ring and its lanes")
    speed_mps: float | None = setting(
        None, "m/s", "cruise speed the oracle and route use; null: the speed limit"
    )
    daylight: str = setting("day", "", "day | night | twilight: the renderer's light")
    surface: str = setting("dry", "", "dry | wet | snow: the renderer's road surface")
    rate_hz: float = setting(10.0, "Hz", "control rate")
    reset_ahead_m: float = setting(
        20.0, "m", "after a failure the ego restarts on the lane centre this far on"
    )
    max_time_factor: float = setting(3.0, "-", "an instance stops after this times the time its length takes")
    confidence: float = setting(0.95, "fraction", "confidence level of the MDBF interval")
    batch: int = setting(16, "count", "instances per model call")
    rollout_steps: int = setting(40, "steps", "frames of the rollout figure")
    vehicle: VehicleParams = setting(VehicleParams, "", "kinematic bicycle model")
    controller: ControllerGains = setting(
        ControllerGains, "", "pure pursuit on the predicted path, PID on the speed it implies"
    )
    diagnosis: DiagnosisSettings = setting(
        DiagnosisSettings, "", "why the policy leaves the road (diagnosis.json, diagnosis.png, the report)"
    )


@dataclass
class PlanCheckConfig:
    scenario: str = setting("turning", "name", "action type the curated rung is rich in")
    rung: str | None = setting(
        None, "name", "natural rung the curated one matches in hours, e.g. 4h; null: the ladder's second-largest"
    )
    seeds: list[int] | None = setting(
        None, "ints", "training seeds of both rungs' runs; null: the study's (fit_laws.seeds, else train.seed)"
    )


@dataclass
class PlanDataConfig:
    targets: dict[str, Any] = setting(
        {
            "lane_keeping": None,
            "lane_change": -0.05,
            "lane_change_left": None,
            "lane_change_right": None,
            "turning": -0.05,
        },
        "fraction",
        "action type -> change of its FDE to reach, relative to the law's value at current_hours: "
        '-0.05 or "-5%"; null: not planned',
        keys={
            "lane_keeping": "lane keeping (fit-laws' lane_keeping) [fraction]",
            "lane_change": "both lane changes together [fraction]",
            "lane_change_left": "left lane changes, where fit-laws fitted them apart [fraction]",
            "lane_change_right": "right lane changes, where fit-laws fitted them apart [fraction]",
            "turning": "turns [fraction]",
        },
    )
    group: str | None = setting(
        None, "name", "fit-laws group whose laws are planned, e.g. rn18-1cam; null: the first of Table 2"
    )
    current_hours: float | None = setting(
        None,
        "h",
        "hours held now, where the targets start from; null: the largest rung fitted (a laws_csv: its "
        "current_hours column)",
    )
    capacity: float | None = setting(
        None,
        "x",
        "most hours collectable like one cluster, as a multiple of its hours in the train pool; null: "
        'unbounded ("collect more like cluster X")',
    )
    on_unreachable: str = setting(
        "error",
        "",
        "error: a target below a law's floor (or without a law) stops with one line | note: the plan "
        "lists it and plans the others",
    )
    laws_csv: str | None = setting(
        None,
        "path",
        "a laws table instead of the study's fit-laws "
        "(group,scenario,estimator,normaliser,<parameters>[,replicate,current_hours]; e.g. a plan-data "
        "laws.csv)",
    )
    clusters_csv: str | None = setting(
        None,
        "path",
        "cluster compositions instead of the study's split and labels (cluster,hours,<action type "
        "hours>...); null with laws_csv: natural mix only",
    )
    figure: bool = setting(True, "bool", "write figures/plan.png")
    check: PlanCheckConfig = setting(
        PlanCheckConfig, "", "the held-out test of the plan's assumption (pipeline.plan_check)"
    )


@dataclass
class PipelineConfig:
    plan: bool = setting(True, "bool", "write the schedule plan (paper Figure 3)")
    closed_loop: bool = setting(True, "bool", "drive every trained run in the closed loop for MDBF")
    plan_data: bool = setting(
        False, "bool", "write the data-collection plan after fit-laws (plan_data.targets; docs/plan-data.md)"
    )
    plan_check: bool = setting(
        False,
        "bool",
        "test plan-data's assumption: train and evaluate the curated rung plan_data.check with the study's "
        "seeds before plan-data (off where pipeline.budget_s cannot hold it)",
    )
    report: bool = setting(True, "bool", "write <root>/report/report.md and report.html at the end")
    budget_s: float | None = setting(
        None,
        "s",
        "size the study to this wall time from a few-second probe of the machine (training/budget.py: "
        "fewer closed-loop km, then fewer steps, then a smaller world); null: as configured",
    )
    budget_seeds: int = setting(
        1,
        "count",
        "seeds a rung trains where budget_s allows them (seeds first to go where it does not); the "
        "study's own seeds when it sets more",
    )


@dataclass
class ReportConfig:
    html: bool = setting(True, "bool", "also write report.html, self-contained: figures inlined as base64")
    sample_runs: int = setting(
        3,
        "runs",
        "runs whose own figures (trajectories, failures, rollout) are shown: smallest, middle, largest rung",
    )
    dpi: int = setting(110, "dots per inch", "resolution of the figures the report draws itself")
    protocol_why: dict[str, str] = setting(
        unit="text",
        help="config key -> why this profile departs from the paper there (the Protocol table's last column)",
        factory=dict,
    )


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
