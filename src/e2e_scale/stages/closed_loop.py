"""`e2e-scale closed-loop dataset=<rung>`: drive a trained run in a simulator loop and report MDBF (§5.3).

Loads the ``train`` artifact of the same config (as ``evaluate`` does), drives it through the synthetic
world's highway lane-keeping scenarios (``sim=world``) at ``closed_loop.rate_hz`` with a pure-pursuit /
PID controller on a kinematic bicycle, counts every time the footprint leaves the road (and resets onto
the lane centre further on), and writes ``metrics.json`` (MDBF per scenario with its Poisson interval, or
"no failure in D km" as a lower bound), ``metrics.csv`` (the same in fit-laws' long format),
``failures.csv``, ``failures.png`` (top-down view of each failure) and a short rollout (``rollout.gif``
and ``rollout.png``: front camera and predicted path). The oracle planner drives the same scenarios first,
as a sanity check of the scenarios and the controller.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict
from pathlib import Path

import hydra
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.sim import figures
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.loop import LoopResult, LoopSettings, Renderer, run_loop
from e2e_scale.sim.mdbf import mdbf
from e2e_scale.sim.policies import ModelPolicy, OraclePolicy
from e2e_scale.sim.scenarios import SCENARIOS, Instance, Scenario, instances, world_scenario
from e2e_scale.sim.vehicle import VehicleParams
from e2e_scale.stages import train as train_stage
from e2e_scale.stages._runner import run_stage, task_overrides, user_errors_as_one_line
from e2e_scale.stages.registry import artifact_for, train_image_size, train_run_name
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)


def check_config(cfg: DictConfig) -> None:
    """Start-up checks of the closed_loop section (the train checks run too)."""
    train_stage.check_config(cfg)
    c = cfg.closed_loop
    if c.sim != "world":
        raise UserError(
            f"closed_loop.sim={c.sim}: only sim=world is available (highway_env is not built yet)"
        )
    unknown = [s for s in c.scenarios if s not in SCENARIOS]
    if unknown or not c.scenarios:
        raise UserError(f"closed_loop.scenarios={list(c.scenarios)}: choose from {', '.join(SCENARIOS)}")
    if c.rate_hz <= 0 or c.length_km <= 0 or c.instances < 1 or c.batch < 1 or c.ring_scale <= 0:
        raise UserError(
            "closed_loop: need rate_hz > 0, length_km > 0, ring_scale > 0, instances >= 1, batch >= 1"
        )
    if not 0 < c.confidence < 1:
        raise UserError(f"closed_loop.confidence={c.confidence}: must lie in (0, 1)")


def check_checkpoint(model, cfg: DictConfig, run: str) -> None:
    """The checkpoint must have the backbone and cameras the config asks for."""
    spec = model.spec
    want_cams = tuple(cfg.cameras.views)
    if spec.backbone != cfg.backbone.name or tuple(spec.cameras) != want_cams:
        raise UserError(
            f"closed-loop {run}: the checkpoint has backbone={spec.backbone} cameras={list(spec.cameras)} "
            f"but the config asks for backbone={cfg.backbone.name} cameras={list(want_cams)}; fix the config"
        )


def scenarios_from_config(cfg: DictConfig) -> tuple[list[Scenario], list[Instance]]:
    c = cfg.closed_loop
    scs = [
        world_scenario(
            name,
            int(c.region),
            int(c.map_seed),
            float(c.ring_scale),
            float(c.length_km),
            c.speed_mps,
            str(c.daylight),
            str(c.surface),
        )
        for name in c.scenarios
    ]
    insts = [inst for k, sc in enumerate(scs) for inst in instances(sc, k, int(c.instances))]
    return scs, insts


def settings_from_config(
    cfg: DictConfig, record: bool
) -> tuple[VehicleParams, ControllerGains, LoopSettings]:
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
    out = {}
    groups = {sc.name: [i for i, inst in enumerate(insts) if inst.scenario == k] for k, sc in enumerate(scs)}
    groups["all"] = list(range(len(insts)))
    for name, idx in groups.items():
        dist_km = float(result.distance_m[idx].sum() / 1000.0)
        fails = sum(result.failures_of(i) for i in idx)
        out[name] = mdbf(dist_km, fails, confidence)
    return out


def build(cfg: DictConfig, artifact: Artifact, out: Path, trained: Path) -> BuildResult:
    run = train_run_name(cfg)
    rt = train_stage.setup_runtime(cfg)
    model, meta = train_stage.load_trained(trained, rt.device)
    check_checkpoint(model, cfg, run)
    from e2e_scale.world.render import camera_rig

    cam = cfg.camera
    rig = camera_rig(
        list(cfg.cameras.views),
        int(cam.width),
        int(cam.height),
        float(cam.hfov_deg),
        float(cam.side_yaw_deg),
        float(cam.mount_height_m),
        float(cam.mount_forward_m),
    )
    size = train_image_size(cfg)
    renderer = Renderer(rig, tuple(size) if size else None)
    scs, insts = scenarios_from_config(cfg)
    vehicle, gains, settings = settings_from_config(cfg, record=True)
    confidence = float(cfg.closed_loop.confidence)
    try:
        oracle = run_loop(scs, insts, OraclePolicy(), vehicle, gains, settings)
        result = run_loop(
            scs,
            insts,
            ModelPolicy(model, rt.device),
            vehicle,
            gains,
            settings,
            renderer,
            distance_bins_m=model.spec.distance_bins_m,
            progress=True,
        )
    except UserError as err:
        raise UserError(f"closed-loop {run}: {err}") from None
    metrics = scenario_metrics(scs, insts, result, confidence)
    oracle_metrics = scenario_metrics(scs, insts, oracle, confidence)
    steps_per_s = result.steps / max(sum(result.seconds.values()), 1e-9)
    doc = {
        **meta,
        "run": run,
        "train_artifact": str(trained),
        "sim": str(cfg.closed_loop.sim),
        "scenarios": metrics,
        "oracle": oracle_metrics,
        "instances": [
            {
                "instance": i,
                "scenario": scs[inst.scenario].name,
                "start_lane": inst.route.lane_ids[0],
                "distance_km": float(result.distance_m[i] / 1000),
                "failures": result.failures_of(i),
            }
            for i, inst in enumerate(insts)
        ],
        "timeouts": result.timeouts,
        "steps": result.steps,
        "steps_per_s": steps_per_s,
        "seconds": result.seconds,
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    pd.DataFrame([asdict(f) for f in result.failures], columns=list(_FAILURE_COLUMNS)).to_csv(
        out / "failures.csv", index=False
    )
    long_rows(metrics, meta).to_csv(out / "metrics.csv", index=False)
    figures.failure_plot(scs, insts, result, out / "failures.png")
    figures.write_rollout(
        result, out / "rollout.gif", out / "rollout.png", fps=float(cfg.closed_loop.rate_hz)
    )
    for name, m in metrics.items():
        log.info("closed-loop %s %s: %s", run, name, m["text"])
    summary = {
        **meta,
        **{f"{name}_mdbf_km": m["estimate"] for name, m in metrics.items()},
        **{f"{name}_mdbf_lower_km": round(m["lower"], 4) for name, m in metrics.items()},
        **{f"{name}_failures": m["failures"] for name, m in metrics.items()},
        "oracle_failures": oracle_metrics["all"]["failures"],
    }
    counts = {"instances": len(insts), "failures": len(result.failures), "steps": result.steps}
    return BuildResult(counts=counts, summary=summary)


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
    trained = artifact_for("train", cfg, task_overrides()).require()
    path = run_stage(cfg, "closed-loop", lambda c, art, tmp: build(c, art, tmp, trained))
    log.info("closed-loop: %s", path / "metrics.json")
    return path


@hydra.main(config_path=str(CONFIG_DIR), config_name="closed-loop", version_base="1.3")
def main(cfg: DictConfig) -> None:
    user_errors_as_one_line("closed-loop", lambda: run(cfg))
