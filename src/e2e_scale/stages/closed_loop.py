"""`e2e-scale closed-loop dataset=<rung>`: drive a trained run in a simulator loop and report MDBF (§6.3).

Loads the ``train`` artifact of the same config (as ``evaluate`` does) and drives it at
``closed_loop.rate_hz`` with a pure-pursuit / PID controller through
- ``sim=world``: the synthetic world's highway lane-keeping rings (and urban grids) on our kinematic
  bicycle, or
- ``sim=highway_env``: highway-env's road networks (a curved circuit, a winding road), its IDM/MOBIL
  traffic and its ego dynamics (``pip install -e '.[sim]'``),
counts every time the footprint leaves the road (and resets onto the lane centre further on), and writes
``metrics.json`` (MDBF per scenario with its Poisson interval, or "no failure in D km" as a lower bound,
and the run's hours, backbone, cameras, seed and whether its world had recovery data), ``metrics.csv``
(the same in fit-laws' long format), ``failures.csv``, ``failures.png`` (top-down view of each failure),
a short rollout (``rollout.gif``, ``rollout.mp4``, ``rollout.png``: front camera and predicted path) and,
once the same run was driven with and without ``generate.recovery``, ``recovery_comparison.md``. The
oracle planner drives the same scenarios first, as a sanity check of the scenarios and the controller.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.sim import backends
from e2e_scale.stages import registry
from e2e_scale.stages._runner import FramesStage, run_on, task_overrides
from e2e_scale.stages.contract import RUN, Input, Reader, section
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import Artifact, BuildResult

if TYPE_CHECKING:
    from e2e_scale.sim.controller import ControllerGains
    from e2e_scale.sim.diagnosis import DiagnosisSettings
    from e2e_scale.sim.loop import DynamicsFactory, LoopResult, LoopSettings
    from e2e_scale.sim.scenarios import Instance, Scenario
    from e2e_scale.sim.vehicle import VehicleParams

log = logging.getLogger(__name__)


def check_config(cfg: DictConfig) -> None:
    """Start-up checks of the closed_loop section and its simulator backend (the train checks run too)."""
    from e2e_scale.sim.backends import backend_of
    from e2e_scale.training.runtime import check_train_config

    check_train_config(cfg)
    c = loop_config(cfg)
    backend_of(c).check(c)
    if c.rate_hz <= 0 or c.length_km <= 0 or c.instances < 1 or c.batch < 1 or c.ring_scale <= 0:
        raise UserError(
            "closed_loop: need rate_hz > 0, length_km > 0, ring_scale > 0, instances >= 1, batch >= 1"
        )
    if not 0 < c.confidence < 1:
        raise UserError(f"closed_loop.confidence={c.confidence}: must lie in (0, 1)")
    dc = c.diagnosis
    if (
        dc.shadow_every < 1
        or dc.probe_poses < 1
        or not (dc.lookahead_s and dc.speed_factors and dc.offsets_m)
    ):
        raise UserError(
            "closed_loop.diagnosis: need shadow_every >= 1, probe_poses >= 1 and at least one value in "
            "lookahead_s, speed_factors and offsets_m"
        )


def loop_config(cfg: DictConfig) -> DictConfig:
    """The closed_loop section with ``ring_scale: null`` resolved to the world's ring size, so the rings
    driven have the curvature of the roads the model was trained on (smaller rings curve beyond the
    training motorways'; docs/benchmarks.md has the diagnosis)."""
    c = cfg.closed_loop
    if c.get("ring_scale") is not None:
        return c
    c = c.copy()
    world = cfg.get("world")
    c.ring_scale = float(world.ring_scale) if world is not None and "ring_scale" in world else 1.0
    return c


def check_checkpoint(model, cfg: DictConfig, run: str) -> None:
    """The checkpoint must have the backbone and cameras the config asks for."""
    spec = model.spec
    want_cams = tuple(cfg.cameras.views)
    if spec.backbone != cfg.backbone.name or tuple(spec.cameras) != want_cams:
        raise UserError(
            f"closed-loop {run}: the checkpoint has backbone={spec.backbone} cameras={list(spec.cameras)} "
            f"but the config asks for backbone={cfg.backbone.name} cameras={list(want_cams)}; fix the config"
        )


def scenarios_from_config(
    cfg: DictConfig, vehicle: VehicleParams | None = None
) -> tuple[list[Scenario], list[Instance], DynamicsFactory | None]:
    """The scenarios, their instances and the dynamics that drive them (None: our bicycle), from the
    configured backend (``closed_loop/sim``)."""
    from e2e_scale.sim.backends import backend_of
    from e2e_scale.sim.vehicle import VehicleParams

    loop = loop_config(cfg)
    return backend_of(loop).build(loop, vehicle or VehicleParams())


def settings_from_config(
    cfg: DictConfig, record: bool
) -> tuple[VehicleParams, ControllerGains, LoopSettings]:
    from e2e_scale.sim.controller import ControllerGains
    from e2e_scale.sim.loop import LoopSettings
    from e2e_scale.sim.vehicle import VehicleParams

    c = cfg.closed_loop
    settings = LoopSettings(
        rate_hz=float(c.rate_hz),
        reset_ahead_m=float(c.reset_ahead_m),
        max_time_factor=float(c.max_time_factor),
        record_steps=int(c.rollout_steps) if record else 0,
        batch=int(c.batch),
    )
    return VehicleParams(**dict(c.vehicle)), ControllerGains(**dict(c.controller)), settings


def scenario_metrics(
    scs: list[Scenario], insts: list[Instance], result: LoopResult, confidence: float
) -> dict[str, dict]:
    """MDBF per scenario and over all of them."""
    from e2e_scale.sim.mdbf import mdbf

    out = {}
    groups = {sc.name: [i for i, inst in enumerate(insts) if inst.scenario == k] for k, sc in enumerate(scs)}
    groups["all"] = list(range(len(insts)))
    for name, idx in groups.items():
        dist_km = float(result.distance_m[idx].sum() / 1000.0)
        fails = sum(result.failures_of(i) for i in idx)
        members = set(idx)
        out[name] = {
            **mdbf(dist_km, fails, confidence),
            "collisions": sum(c.instance in members for c in result.collisions),
        }
    return out


@dataclass
class Course:
    """What a closed-loop run drives that does not depend on the model: the scenarios, their instances,
    the dynamics, the oracle's drive and its controller sweep (~6 s a rung on the demo)."""

    scenarios: list
    instances: list
    dynamics: Any
    oracle: LoopResult
    drive: tuple  # (vehicle, gains, settings) the oracle drove with
    sweeps: dict = field(default_factory=dict)  # the oracle's controller sweep per diagnosis setting

    def oracle_sweep(self, d: DiagnosisSettings) -> pd.DataFrame:
        from e2e_scale.sim.diagnosis import oracle_sweep

        key = repr(d)
        if key not in self.sweeps:
            self.sweeps[key] = oracle_sweep(self.scenarios, self.instances, *self.drive, d)
        return self.sweeps[key]


_COURSE: dict[str, Course] = {}  # the last course of this process: the pipeline drives every rung on it


def course_for(
    cfg: DictConfig, vehicle: VehicleParams, gains: ControllerGains, settings: LoopSettings
) -> Course:
    """The course of this config (its closed_loop section and camera), built and driven by the oracle
    once per process."""
    from e2e_scale.sim.loop import run_loop
    from e2e_scale.sim.policies import OraclePolicy

    key = json.dumps(
        {"closed_loop": to_container(loop_config(cfg)), "camera": to_container(cfg.camera)},
        sort_keys=True,
        default=str,
    )
    if key not in _COURSE:
        scs, insts, dynamics = scenarios_from_config(cfg, vehicle)
        oracle = run_loop(scs, insts, OraclePolicy(), vehicle, gains, settings, dynamics=dynamics)
        _COURSE.clear()
        _COURSE[key] = Course(scs, insts, dynamics, oracle, (vehicle, gains, settings))
    return _COURSE[key]


def build(cfg: DictConfig, artifact: Artifact, out: Path, trained: Path) -> BuildResult:
    from e2e_scale.sim import figures
    from e2e_scale.sim.loop import Renderer, run_loop
    from e2e_scale.sim.policies import ModelPolicy
    from e2e_scale.training.checkpoint import load_trained
    from e2e_scale.training.inputs import train_image_size
    from e2e_scale.training.precision import resolve_memory_format
    from e2e_scale.training.runtime import setup_runtime

    run = artifact_for("train", cfg).name
    rt = setup_runtime(str(cfg.train.device), cfg.train.threads, int(cfg.train.workers))
    model, meta = load_trained(trained, rt.device)
    model.set_memory_format(resolve_memory_format(cfg)[0])  # the layout this machine runs fastest
    check_checkpoint(model, cfg, run)
    from e2e_scale.world.camera import rig_from_config

    rig = rig_from_config(cfg.camera, cfg.cameras.views)
    size = train_image_size(cfg)
    renderer = Renderer(rig, tuple(size) if size else None)
    vehicle, gains, settings = settings_from_config(cfg, record=True)
    confidence = float(cfg.closed_loop.confidence)
    try:
        course = course_for(cfg, vehicle, gains, settings)
        scs, insts, dynamics, oracle = course.scenarios, course.instances, course.dynamics, course.oracle
        result = run_loop(
            scs,
            insts,
            ModelPolicy(model, rt.device),  # fp32: bf16 measured slower here (benchmarks/closed_loop.py)
            vehicle,
            gains,
            settings,
            renderer,
            distance_bins_m=model.spec.distance_bins_m,
            progress=True,
            dynamics=dynamics,
        )
        diag = None
        if cfg.closed_loop.diagnosis.enabled:
            from e2e_scale.sim.diagnosis import DiagnosisSettings, diagnose

            d_cfg = DiagnosisSettings(**to_container(cfg.closed_loop.diagnosis))
            diag = diagnose(
                scs,
                insts,
                ModelPolicy(model, rt.device),
                result,
                oracle,
                vehicle,
                gains,
                settings,
                renderer,
                model.spec.distance_bins_m,
                d_cfg,
                course.oracle_sweep(d_cfg),
            )
    except UserError as err:
        raise UserError(f"closed-loop {run}: {err}") from None
    metrics = scenario_metrics(scs, insts, result, confidence)
    oracle_metrics = scenario_metrics(scs, insts, oracle, confidence)
    steps_per_s = result.steps / max(sum(result.seconds.values()), 1e-9)
    total = metrics["all"]
    doc = {
        **meta,
        "run": run,
        "train_artifact": str(trained),
        "sim": backends.key_of(cfg.closed_loop)["sim"],
        "recovery": recovery_enabled(cfg),
        # the headline over every scenario, for the MDBF-vs-hours comparison across runs
        "distance_km": total["distance_km"],
        "failures": total["failures"],
        "mdbf_km": total["estimate"],
        "mdbf_lower_km": total["lower"],
        "mdbf_upper_km": total["upper"],
        "confidence": confidence,
        "collisions": total["collisions"],
        "scenarios": metrics,
        "oracle": oracle_metrics,
        "instances": [
            {
                "instance": i,
                "scenario": scs[inst.scenario].name,
                "start_lane": inst.route.lane_ids[0],
                "distance_km": float(result.distance_m[i] / 1000),
                "failures": result.failures_of(i),
                "collisions": sum(c.instance == i for c in result.collisions),
            }
            for i, inst in enumerate(insts)
        ],
        "timeouts": result.timeouts,
        "steps": result.steps,
        "steps_per_s": steps_per_s,
        "seconds": result.seconds,
    }
    if diag is not None:
        doc["diagnosis"] = write_diagnosis(diag, out)
    doc["recovery_comparison"] = write_recovery_comparison(cfg, doc, out)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    pd.DataFrame([asdict(f) for f in result.failures], columns=list(_FAILURE_COLUMNS)).to_csv(
        out / "failures.csv", index=False
    )
    long_rows(metrics, meta).to_csv(out / "metrics.csv", index=False)
    figures.failure_plot(scs, insts, result, out / "failures.png")
    _written, rollout_note = figures.write_rollout(
        result,
        out / "rollout.gif",
        out / "rollout.png",
        fps=float(cfg.closed_loop.rate_hz),
        path_mp4=out / "rollout.mp4",
    )
    for name, m in metrics.items():
        log.info("closed-loop %s %s: %s", run, name, m["text"])
    summary = {
        **meta,
        **{f"{name}_mdbf_km": m["estimate"] for name, m in metrics.items()},
        **{f"{name}_mdbf_lower_km": round(m["lower"], 4) for name, m in metrics.items()},
        **{f"{name}_failures": m["failures"] for name, m in metrics.items()},
        "oracle_failures": oracle_metrics["all"]["failures"],
        **(diag.summary() if diag is not None else {}),
        "collisions": metrics["all"]["collisions"],
        **({"rollout_note": rollout_note} if rollout_note else {}),
    }
    counts = {"instances": len(insts), "failures": len(result.failures), "steps": result.steps}
    return BuildResult(counts=counts, summary=summary)


def write_diagnosis(diag, out: Path) -> dict:
    """``diagnosis.json`` (the tables), ``diagnosis_shadow.csv`` (per frame) and ``diagnosis.png``;
    returns what metrics.json carries under ``diagnosis``."""
    from e2e_scale.sim import figures

    doc = {
        "curves": diag.curves.to_dict(orient="records"),
        "failure_sides": diag.sides["side"].value_counts().to_dict() if len(diag.sides) else {},
        "curvature": diag.agreement,
        "shadow_errors_m": {
            k: float(diag.shadow[k].abs().mean()) if len(diag.shadow) else None
            for k in ("lateral_err_1s_m", "lateral_err_3s_m", "longitudinal_err_3s_m")
        },
        "oracle_sweep": diag.sweep.to_dict(orient="records"),
        "offset_response": diag.response.to_dict(orient="records"),
        "return_gain_3s": diag.summary()["return_gain_3s"],
    }
    (out / "diagnosis.json").write_text(json.dumps(doc, indent=2, default=float))
    diag.shadow.to_csv(out / "diagnosis_shadow.csv", index=False)
    figures.diagnosis_plot(
        diag.offsets, diag.shadow["kappa_true"], diag.shadow["kappa_pred"], diag.sweep, out / "diagnosis.png"
    )
    return doc


def recovery_counterpart(cfg: DictConfig, overrides: list[str]) -> Artifact:
    """The closed-loop artifact of the same run, world and loop with ``generate.recovery`` flipped."""
    flipped = cfg.copy()
    flipped.generate.recovery = not recovery_enabled(cfg)
    kept = [o for o in overrides if not o.startswith(("generate.recovery=", "force="))]
    return artifact_for(
        "closed-loop", flipped, [*kept, f"generate.recovery={str(flipped.generate.recovery).lower()}"]
    )


def write_recovery_comparison(cfg: DictConfig, doc: dict, out: Path) -> dict:
    """``recovery_comparison.md`` once the counterpart run (with/without recovery data) was driven;
    else a note naming the command that drives it."""
    from e2e_scale.sim.compare import recovery_comparison, recovery_markdown

    other = recovery_counterpart(cfg, task_overrides())
    if not other.complete:
        return {"status": "missing", "counterpart": other.build_command}
    theirs = json.loads((other.path / "metrics.json").read_text())
    without, with_rec = (theirs, doc) if doc["recovery"] else (doc, theirs)
    (out / "recovery_comparison.md").write_text(recovery_markdown(without, with_rec))
    for row in recovery_comparison(without, with_rec).itertuples(index=False):
        log.info(
            "recovery data, %s: MDBF %s km without, %s km with",
            row.scenario,
            row.mdbf_km_without,
            row.mdbf_km_with,
        )
    return {
        "status": "compared",
        "counterpart": str(other.path),
        "rows": recovery_comparison(without, with_rec).to_dict(orient="records"),
    }


def recovery_enabled(cfg: DictConfig) -> bool:
    """Whether the run's world was generated with recovery data (``generate.recovery``)."""
    gen = cfg.get("generate")
    return bool(gen is not None and gen.get("recovery", False))


def long_rows(metrics: dict[str, dict], meta: dict) -> pd.DataFrame:
    """MDBF in fit-laws' long format (hours, value, metric, scenario, backbone, cameras, seed), as evaluate
    writes FDE: the closed-loop vs open-loop comparison over training hours reads both."""
    rows = []
    for scenario, m in metrics.items():
        for metric, value in (
            ("mdbf_km", m["estimate"]),
            ("mdbf_lower_km", m["lower"]),
            ("failures", m["failures"]),
            ("distance_km", m["distance_km"]),
        ):
            rows.append(
                {
                    "hours": float(meta["hours"]),
                    "value": float("nan") if value is None else float(value),
                    "metric": metric,
                    "scenario": scenario,
                    "backbone": meta["backbone"],
                    "cameras": meta["cameras"],
                    "seed": meta["seed"],
                }
            )
    return pd.DataFrame(rows)


_FAILURE_COLUMNS = ("instance", "scenario", "step", "x", "y", "heading", "distance_m")


def run(cfg: DictConfig) -> Path:
    check_config(cfg)
    return run_on(cfg, "closed-loop", "train", build)


class ClosedLoopReader(Reader):
    """MDBF of one run per scenario (metrics.json) and the failures it counted."""

    def document(self) -> dict:
        """metrics.json: the run's hours, backbone, cameras, seed, per-scenario MDBF and the oracle's."""
        return json.loads((self.path / "metrics.json").read_text())

    def failures(self) -> pd.DataFrame:
        return pd.read_csv(self.path / "failures.csv")

    def diagnosis(self) -> dict | None:
        """diagnosis.json: lateral error by curvature, failure sides, predicted vs true curvature, the
        oracle's controller sweep; None when driven with ``closed_loop.diagnosis.enabled=false``."""
        path = self.path / "diagnosis.json"
        return json.loads(path.read_text()) if path.exists() else None


class ClosedLoop(FramesStage):
    # 2: rings of the world's size by default, and the failure diagnosis (diagnosis.json/.png)
    schema_version = 2
    name = "closed-loop"
    help = "drive the model in a simulator loop and report MDBF"
    scope = RUN
    inputs = (Input("train"),)
    reader = ClosedLoopReader
    optional = True

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        # the batch only changes how fast the loop runs; the camera rig changes what the model sees
        # the backend's name, and its own settings under it: another backend's settings never enter the key
        c = loop_config(cfg)
        loop = {**section(c, exclude=("batch", "sim")), **backends.key_of(c)}
        return registry.artifact_for("train", cfg).name, {
            "closed_loop": loop,
            "camera": to_container(cfg.camera),
        }

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.pipeline.closed_loop)

    def build_run(self, cfg: DictConfig) -> Path:
        return run(cfg)


STAGE = ClosedLoop()
