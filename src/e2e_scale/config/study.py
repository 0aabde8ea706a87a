"""The study stages' config sections: fit-laws, model, train, evaluate, plan, closed loop, plan-data,
pipeline, report."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from e2e_scale.fields import setting
from e2e_scale.laws.settings import ProtocolSettings
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.diagnosis import DiagnosisSettings
from e2e_scale.sim.vehicle import VehicleParams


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
        None,
        "name",
        "natural rung the curated one matches in hours, e.g. 4h; null: the ladder's second-largest",
    )
    seeds: list[int] | None = setting(
        None,
        "ints",
        "training seeds of both rungs' runs; null: the study's (fit_laws.seeds, else train.seed)",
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
