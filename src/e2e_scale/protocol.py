"""The paper's protocol as data, and where a composed config departs from it.

:data:`PAPER` lists the settings of Naumann et al. (CVPRW 2025) that change what a scaling curve measures,
each with the paper's value and the section that states it. :func:`differences` compares a composed config
against it, so a report says in one table how a run's protocol differs from the paper's (a demo curve is
never mistaken for the paper's) without anyone writing that table by hand per profile::

    from e2e_scale import protocol, study
    protocol.differences(study.compose(["profile=demo"]))   # setting, paper, this run, paper section

Values are read from the config with :func:`read` (a dotted key) or a small function where the setting is
derived (the learning rate at the batch, the frame rate from the generator's stride). Settings of the
synthetic world's generator apply only where no ``source=`` names real logs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import pandas as pd
from omegaconf import DictConfig, OmegaConf

from e2e_scale.geo.ladder import ladder_sizes
from e2e_scale.laws.settings import ProtocolSettings, selection_rungs
from e2e_scale.protocol_choices import (
    NOT_STATED,
    PAPER_PREDICTION_PARAMS,
    anchor_score,
    grid_runs,
    never,
    objective,
    params_text,
    prediction_params,
    scenarios,
    simulator,
    turn_rule,
)

#: columns of :func:`differences`
COLUMNS = ("setting", "paper", "this run", "paper section", "why")
_MISSING = object()


def read(cfg: DictConfig, key: str) -> Any:
    """The plain value of a dotted config key (lists and mappings as Python containers)."""
    value = OmegaConf.select(cfg, key, default=_MISSING)
    if value is _MISSING:
        raise KeyError(f"config has no key {key!r}")
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def same(a: Any, b: Any) -> bool:
    """Equal as settings: numbers within a relative 1e-9 (so 16 equals 16.0), containers element-wise."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool | str):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)
    return a == b


def show(value: Any) -> str:
    """A setting's value as the report shows it: ``none`` for null, lists comma-separated."""
    if value is None:
        return "none"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return ", ".join(show(v) for v in value)
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {show(v)}" for k, v in value.items())
    return str(value)


@dataclass(frozen=True)
class Setting:
    """One setting of the paper's protocol: the config keys it reads, the paper's value, where it says so."""

    label: str  # what the setting is, in words, with its unit
    keys: tuple[str, ...]  # config keys it reads (shown in the table)
    paper: Any  # the paper's value, in the form ``value`` returns
    section: str  # where the paper states it
    value: Callable[[DictConfig], Any] | None = None  # None: the key's value (a tuple of the keys' values)
    equal: Callable[[Any, Any], bool] = same  # whether this run's value is the paper's
    text: Callable[[Any], str] = show  # a value as the table shows it
    applies: Callable[[DictConfig], bool] = lambda cfg: True  # False: the setting means nothing here

    def of(self, cfg: DictConfig) -> Any:
        """This setting's value in ``cfg``."""
        if self.value is not None:
            return self.value(cfg)
        values = tuple(read(cfg, k) for k in self.keys)
        return values[0] if len(values) == 1 else values


# ---- derived values ----------------------------------------------------------------------------------------
def _synthetic(cfg: DictConfig) -> bool:
    return not cfg.source


def _data(cfg: DictConfig) -> tuple[str, str]:
    if cfg.source:
        return ("real driving logs", f"`source={cfg.source}`")
    return ("synthetic world", f"{float(cfg.world.hours):g} h, `world.seed={cfg.world.seed}`")


def _data_text(v: tuple[str, str]) -> str:
    return f"{v[0]} ({v[1]})" if v[1] else v[0]


def _size_text(v: tuple[Any, Any]) -> str:
    return f"{v[0]}×{v[1]}"


def _training_image(cfg: DictConfig) -> tuple[Any, Any]:
    """The size the model sees: ``train.image_*``, else the frames' own (the generator's camera)."""
    t = cfg.train
    return (t.image_width or cfg.camera.width, t.image_height or cfg.camera.height)


def _frame_rate(cfg: DictConfig) -> float:
    return float(cfg.world.state_rate_hz) / int(cfg.camera.stride)


def _range_text(v: tuple[Any, Any]) -> str:
    return f"{float(v[0]):g} … {float(v[1]):g}"


def _backbones(cfg: DictConfig) -> list[str]:
    return list(cfg.fit_laws.backbones or [cfg.backbone.name])


def _camera_sets(cfg: DictConfig) -> list[str]:
    return list(cfg.fit_laws.camera_sets or [cfg.cameras.name])


def _selection_rungs(cfg: DictConfig) -> tuple[int, int]:
    """Rungs the selection fits and scores on this config's ladder (a short one shrinks the fit)."""
    ladder = cfg.ladder
    hours = cfg.fit_laws.ladder_hours or ladder_sizes(float(ladder.min_hours), float(ladder.max_hours))
    return selection_rungs(ProtocolSettings.from_mapping(cfg.fit_laws), len(hours))


def _three_camera_top(cfg: DictConfig) -> float:
    """The largest rung the 3-camera runs train on: their cap, or the ladder's top."""
    cap = float((cfg.fit_laws.max_hours_by_cameras or {}).get("three", math.inf))
    return min(cap, float(cfg.ladder.max_hours))


#: the ODD dimensions whose target mix the paper prints (§3.2); speed it names without numbers
ODD_DIMENSIONS = ("road_type", "daylight", "surface")


def _odd_targets(cfg: DictConfig) -> dict[str, Any]:
    targets = read(cfg, "split.odd_targets") or {}
    return {dim: targets.get(dim) for dim in ODD_DIMENSIONS}


def _runs_per_rung(cfg: DictConfig) -> int:
    return len(cfg.fit_laws.seeds or [cfg.train.seed])


def _lr(cfg: DictConfig) -> tuple[float, int, int]:
    t = cfg.train
    return (float(t.base_lr), int(t.base_batch), int(t.batch_size))


def _lr_equal(a: tuple[float, int, int], b: tuple[float, int, int]) -> bool:
    """The same linear rule: the same learning rate per sample of the batch (base_lr / base_batch)."""
    return same(a[0] / a[1], b[0] / b[1])


def _lr_text(v: tuple[float, int, int]) -> str:
    lr, base, batch = v
    at = "" if batch == base else f" (lr {lr * batch / base:.3g} at batch {batch})"
    return f"{lr:g} at batch {base}, linear in the batch{at}"


def _steps_floor_text(v: int) -> str:
    return "none" if not v else f"{v} steps"


#: the paper's protocol (Naumann et al., "Data Scaling Laws for End-to-End Autonomous Driving", CVPRW 2025)
PAPER: tuple[Setting, ...] = (
    Setting(
        "data",
        ("source",),
        ("real driving logs", "8,000+ h, 10+ countries"),
        "§3 (Dataset Curation)",
        value=_data,
        equal=lambda a, b: a[0] == b[0],
        text=_data_text,
    ),
    Setting(
        "training ladder [h]",
        ("ladder.min_hours", "ladder.max_hours"),
        (16.0, 8192.0),
        "§3: powers of 2 from 16 h to 8192 h",
        text=_range_text,
    ),
    Setting(
        "ladder growth",
        ("ladder.granularity",),
        "cluster",
        "App. A (Data Curation Procedure): each portion grows by whole session clusters",
    ),
    Setting(
        "train / val / test share of hours",
        ("split.ratios",),
        {"train": 0.96, "val": 0.02, "test": 0.02},
        "§3.1 (Geofencing): 96 % / 2 % / 2 %",
    ),
    Setting(
        "geofence H3 resolution [level]",
        ("split.resolution",),
        11,
        "App. A (Data Curation Procedure): 24.91 m edge",
    ),
    Setting(
        "ODD target mix [fraction]",
        ("split.odd_targets",),
        {
            "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
            "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
            "surface": {"dry": 0.70, "wet": 0.25, "snow": 0.05},
        },
        "§3.2 (ODD distribution)",
        value=_odd_targets,
    ),
    Setting(
        "cluster draw pool [fraction]",
        ("split.pool_share",),
        0.5,
        "App. A (Data Curation Procedure): a cluster from the smallest 50 % left",
    ),
    Setting(
        "turn rule",
        ("label.min_turn_deg",),
        "every fork, and only forks",
        "§3.3 (Action Labeling): turning is 'all cases with multiple outgoing longitudinal edges'",
        value=turn_rule,
    ),
    Setting(
        "anchor-path score",
        ("label.alpha", "label.min_score", "label.min_margin"),
        "α·IoU(ego ⊕ 1 m, anchor path ⊕ 1 m) + (1−α)·share inside the lanelets; no floor printed",
        "App. A (Data Curation Procedure): the DMAP score; its α is not printed",
        value=anchor_score,
        equal=never,
    ),
    Setting(
        "camera image [px]",
        ("camera.width", "camera.height"),
        (734, 270),
        "§3: 734×270",
        text=_size_text,
        applies=_synthetic,
    ),
    Setting(
        "camera frame rate [Hz]",
        ("world.state_rate_hz", "camera.stride"),
        10.0,
        "§3: 10 Hz",
        value=_frame_rate,
        applies=_synthetic,
    ),
    Setting(
        "training image [px]",
        ("train.image_width", "train.image_height"),
        (734, 270),
        "§3: 734×270",
        value=_training_image,
        text=_size_text,
        applies=lambda cfg: _synthetic(cfg) or cfg.train.image_width is not None,
    ),
    Setting(
        "backbones",
        ("fit_laws.backbones", "backbone.name"),
        ["rn18", "rn50"],
        "§6.1 (Model Size): ResNet-18 and ResNet-50",
        value=_backbones,
    ),
    Setting(
        "camera sets",
        ("fit_laws.camera_sets", "cameras.name"),
        ["front", "three"],
        "§6.2.3 (ResNet-18 with 3 Cameras)",
        value=_camera_sets,
    ),
    Setting(
        "largest 3-camera rung [h]",
        ("fit_laws.max_hours_by_cameras",),
        1024.0,
        "§6.2.3: 3 cameras on 16 to 1024 h",
        value=_three_camera_top,
        applies=lambda cfg: "three" in _camera_sets(cfg),
    ),
    Setting(
        "trajectory head",
        ("model.prior",),
        "none",
        "§4.2 (Fusion and Trajectory Prediction): waypoints regressed by MLP_traj",
    ),
    Setting(
        "runs per rung",
        ("fit_laws.seeds",),
        1,
        "App. D: one run per size (averaging runs: more compute)",
        value=_runs_per_rung,
    ),
    Setting(
        "base epochs m",
        ("train.base_epochs",),
        2.0,
        "§5.1 (Learning Rate Scheduling): m = 2 in m × (1 + ℓ − k)",
    ),
    Setting(
        "step floor per rung",
        ("train.min_steps",),
        0,
        "§5.1: m × (1 + ℓ − k) epochs, no floor",
        text=_steps_floor_text,
    ),
    Setting("step cap", ("train.max_steps",), None, "§5.1: the full schedule"),
    Setting("epoch floor per rung", ("train.min_epochs",), 0.0, "§5.1: m × (1 + ℓ − k) epochs, no floor"),
    Setting(
        "learning-rate warm-up [steps]",
        ("train.warmup_steps",),
        0,
        "App. E (Hyperparameters): cosine annealing from η_max to 0, no warm-up",
    ),
    Setting(
        "precision", ("train.precision",), "fp32", "App. E (Hyperparameters): FP32; FP16/BF16 were unstable"
    ),
    Setting(
        "effective batch [samples]",
        ("train.batch_size",),
        NOT_STATED,
        "App. E (Hyperparameters): the learning rate is given at batch 1024 and scaled linearly; the batch "
        "trained with is not printed",
        equal=never,
    ),
    Setting(
        "learning rate",
        ("train.base_lr", "train.base_batch"),
        (0.001, 1024, 1024),
        "App. E (Hyperparameters): 0.001 at effective batch 1024",
        value=_lr,
        equal=_lr_equal,
        text=_lr_text,
    ),
    Setting("primary metric", ("fit_laws.metric",), "fde", "§5.2 (Selecting Scaling Law Estimators): FDE"),
    Setting("estimators", ("fit_laws.estimators",), ["M1", "M2", "M3", "M4"], "§5.2: M1-M4"),
    Setting(
        "selection rungs: fit, validate",
        ("fit_laws.selection_fit_rungs", "fit_laws.selection_val_rungs", "fit_laws.short_ladder"),
        (6, 2),
        "§5.2: fit 16-512 h, validate on 1024 and 2048 h",
        value=_selection_rungs,
    ),
    Setting(
        "Table 1 refit rungs",
        ("fit_laws.holdout_fit_rungs",),
        8,
        "§6.2.1: refitted up to 2048 h, tested on 4096 and 8192 h",
    ),
    Setting(
        "number-of-points study [rungs]",
        ("fit_laws.points_rungs",),
        [5, 6, 7, 8],
        "App. C (Table 4): M2 on 5 to 8 points",
    ),
    Setting("camera comparison rung [h]", ("fit_laws.cameras_rung_hours",), 512.0, "§6.2.3: the 512 h split"),
    Setting("miss threshold of MR [m]", ("evaluate.miss_threshold_m",), 2.0, "§6.1 (Metrics): 2.0 m"),
    Setting(
        "runs of the grid per seed",
        ("fit_laws.backbones_by_cameras", "fit_laws.backbones", "fit_laws.camera_sets"),
        27,
        "§6.2: RN18 and RN50 on 16-8192 h (10 + 10), RN18 with 3 cameras on 16-1024 h (7)",
        value=grid_runs,
    ),
    Setting(
        "fusion of image, action and kinematic features",
        (),
        "F_fused = CrossAttn(F_img, [F_action, F_kin])",
        "§4.2 (Fusion and Trajectory Prediction)",
        value=lambda cfg: "F_fused = LayerNorm(F_img + CrossAttn(F_img, [F_action, F_kin]))",
    ),
    Setting(
        "training loss",
        (),
        NOT_STATED,
        "§4-5: no training loss is named",
        value=lambda cfg: "L1 over waypoints and coordinates [m]",
        equal=never,
    ),
    Setting(
        "initialisation",
        (),
        NOT_STATED,
        "§4.1, §6.1: no pretrained weights are named",
        value=lambda cfg: "random (torchvision weights=None), no pretraining",
        equal=never,
    ),
    Setting(
        "prediction module [parameters]",
        ("model.planner_width", "model.planner_layers", "model.token_dim"),
        PAPER_PREDICTION_PARAMS,
        "§6.1 (Model Size): 'The prediction module, containing 7.2 million parameters'",
        value=prediction_params,
        equal=lambda a, b: math.isclose(float(a), float(b), rel_tol=0.005),
        text=params_text,
    ),
    Setting(
        "fitting objective and bounds",
        ("fit_laws.objective",),
        NOT_STATED,
        "§5.2: the laws are fitted 'following' Alabdulmohsin et al.; objective and bounds are not printed",
        value=objective,
        equal=never,
    ),
    Setting(
        "selection tie tolerance [fraction of the lowest validation MSE]",
        ("fit_laws.tie_tolerance",),
        NOT_STATED,
        "App. D: 'Following Occam's Razor, we choose M2 over M4' (M2 and M4 'achieving the lowest MSE')",
        equal=never,
        text=lambda v: v if isinstance(v, str) else f"{100.0 * float(v):g} %",
    ),
    Setting(
        "estimator rule",
        ("fit_laws.selection",),
        "select",
        "§5.2: one estimator, selected on the 1024 and 2048 h validation rungs",
    ),
    Setting(
        "closed-loop simulator",
        ("closed_loop.sim",),
        "NVIDIA DRIVE Sim (photorealistic, realistic physics)",
        "§6.3 (Closed-Loop Evaluation)",
        value=simulator,
        equal=never,
    ),
    Setting(
        "closed-loop scenarios",
        ("closed_loop.scenarios",),
        "two highway scenarios, minimal traffic, lane keeping",
        "§6.3: 'two highway scenarios with minimal traffic interactions'",
        value=scenarios,
        equal=never,
    ),
)

#: what the paper trained on, for the hardware row (App. E: distributed training)
PAPER_DEVICE = "GPU"
PAPER_DEVICE_TEXT = "GPU (8×A100, about 24 h for RN18 on 8192 h)"
PAPER_DEVICE_SECTION = (
    "App. E (Training Time and Hardware): 'training a model with the ResNet-18 backbone on the largest data "
    "split (8192 hours) takes around 24 hours on 8×A-100 GPUs'"
)


def differences(
    cfg: DictConfig,
    reference: Iterable[Setting] = PAPER,
    trained_on: Iterable[str] = (),
) -> pd.DataFrame:
    """One row per setting where ``cfg`` departs from ``reference``: setting (with its config keys), the
    paper's value, this run's and the paper's section. ``trained_on``: the devices the study's training
    runs used ("GPU", "CPU"); where one is not the paper's, a hardware row says so (hardware is no
    setting a profile can change). ``why``: the profile's reason per config key (``report.protocol_why``,
    the measurement a departure rests on), shown beside the setting whose first key it names."""
    why = dict(read(cfg, "report.protocol_why") or {}) if OmegaConf.select(cfg, "report") else {}
    rows = []
    for s in reference:
        if not s.applies(cfg):
            continue
        mine = s.of(cfg)
        if not s.equal(mine, s.paper):
            keys = ", ".join(f"`{k}`" for k in s.keys)
            rows.append(
                {
                    "setting": f"{s.label} ({keys})" if keys else f"{s.label} (code)",
                    "paper": s.text(s.paper),
                    "this run": s.text(mine),
                    "paper section": s.section,
                    "why": why.get(s.keys[0] if s.keys else s.label, ""),
                }
            )
    devices = sorted(set(trained_on))
    if devices and devices != [PAPER_DEVICE]:
        rows.append(
            {
                "setting": "training hardware (the machines of the train artifacts)",
                "paper": PAPER_DEVICE_TEXT,
                "this run": ", ".join(devices),
                "paper section": PAPER_DEVICE_SECTION,
                "why": "",
            }
        )
    return pd.DataFrame(rows, columns=list(COLUMNS))
