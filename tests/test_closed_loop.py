"""Closed-loop simulator (issue 7): bicycle, controller, road checks, MDBF, baselines, and the stage."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pytest
import shapely
import torch

from _closed_loop_helpers import checkpoint, loop_cfg
from e2e_scale.errors import UserError
from e2e_scale.model.network import ModelSpec, TrajectoryModel
from e2e_scale.sim import scenarios as scn
from e2e_scale.sim.controller import ControllerGains, implied_speed, pure_pursuit
from e2e_scale.sim.loop import LoopSettings, Renderer, run_loop
from e2e_scale.sim.mdbf import mdbf
from e2e_scale.sim.policies import ModelPolicy, OraclePolicy, StraightPolicy, VeerPolicy
from e2e_scale.sim.road import DrivableArea, Route
from e2e_scale.sim.vehicle import VehicleParams, VehicleState, footprint_corners, step
from e2e_scale.training.samples import waypoint_times

VEH = VehicleParams()
GAINS = ControllerGains()


@pytest.fixture(scope="module")
def highway():
    """Both highway scenarios of region 0 at a small ring size, 1.5 km each, two instances each."""
    scs = [scn.world_scenario(n, 0, 0, 0.3, 1.5, None) for n in ("motorway", "rural")]
    insts = scn.instances(scs[0], 0, 2) + scn.instances(scs[1], 1, 2)
    return scs, insts


def _lateral_error(route: Route, path: np.ndarray) -> np.ndarray:
    d, _ = route._tree.query(path[:, :2])
    return d


def test_bicycle_respects_limits_and_turns_on_a_circle():
    st = VehicleState.at(np.zeros((1, 3)), 10.0)
    step(st, np.array([5.0]), np.array([50.0]), 0.1, VEH)
    assert st.steer[0] == pytest.approx(VEH.max_steer_rate_radps * 0.1)  # rate-limited
    assert st.speed[0] == pytest.approx(10.0 + VEH.max_accel_mps2 * 0.1)  # acceleration-limited
    st = VehicleState.at(np.zeros((1, 3)), 10.0)
    st.steer[:] = 0.1
    pts = []
    for _ in range(200):
        step(st, st.steer.copy(), np.zeros(1), 0.1, VEH)
        pts.append((st.x[0], st.y[0]))
    radius = VEH.wheelbase_m / np.tan(0.1)  # the kinematic bicycle's turning circle
    r = np.hypot(np.array(pts)[:, 0], np.array(pts)[:, 1] - radius)
    assert np.abs(r - radius).max() < 0.05
    corners = footprint_corners(np.array([[0.0, 0.0, np.pi / 2]]), VEH)[0]
    assert corners[:, 1].max() == pytest.approx(VEH.length_m - VEH.rear_overhang_m)
    assert corners[:, 0].max() == pytest.approx(VEH.width_m / 2)


def test_controller_tracks_a_circle_within_20cm():
    """Pure pursuit + PID on a circular path of 40 m radius at 10 m/s: lateral error below 0.2 m."""
    radius, v = 40.0, 10.0
    th = np.linspace(0, 4 * np.pi, 4000)
    pts = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], axis=1)
    route = Route(pts, ["c"] * len(pts))
    ring = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    disk = np.stack([(radius + 4) * np.cos(ring), radius + (radius + 4) * np.sin(ring)], axis=1)
    area = DrivableArea([disk], "circle")
    sc = scn.Scenario("circle", None, None, {}, area, v, 400.0)
    res = run_loop([sc], [scn.Instance(0, route)], OraclePolicy(), VEH, GAINS, LoopSettings())
    path = res.paths[0]
    assert res.distance_m[0] >= 400.0
    assert _lateral_error(route, path[30:]).max() < 0.2  # after the first 3 s
    assert not res.failures
    assert np.abs(np.diff(path[30:, :2], axis=0)).sum(axis=1).max() < 1.5 * v * 0.1  # no jumps
    # steering towards a point on the left is positive, and the implied speed of a 10 m/s line is 10
    line = np.stack([10 * waypoint_times(), np.zeros(15)], -1)[None]
    assert implied_speed(line, waypoint_times(), 1.0)[0] == pytest.approx(10.0)
    assert pure_pursuit(line + np.array([0.0, 2.0]), np.array([10.0]), VEH.wheelbase_m, GAINS)[0] > 0


def test_oracle_drives_both_world_scenarios_without_failure(highway):
    scs, insts = highway
    res = run_loop(scs, insts, OraclePolicy(), VEH, GAINS, LoopSettings())
    assert not res.failures and res.timeouts == 0
    assert (res.distance_m >= 1500.0).all()
    for inst, path in zip(insts, res.paths, strict=True):
        assert _lateral_error(inst.route, path).max() < 0.5
        # the scenario curves: the heading turns by a good part of a circle over 1.5 km
        assert np.ptp(np.unwrap(path[:, 2])) > 0.5


def test_straight_and_veering_planners_fail_and_are_reset(highway):
    scs, insts = highway
    for policy in (StraightPolicy(), VeerPolicy(60.0)):
        res = run_loop(scs, insts, policy, VEH, GAINS, LoopSettings(reset_ahead_m=15.0))
        for i in range(len(insts)):
            assert res.failures_of(i) >= 3, (type(policy).__name__, i)
        # every failure leaves the road and the reset puts the ego back on its route's lane centre
        for f in res.failures[:10]:
            sc = scs[insts[f.instance].scenario]
            corners = footprint_corners(np.array([[f.x, f.y, f.heading]]), VEH)
            assert not sc.drivable.contains(corners).all()
            after = res.paths[f.instance][f.step + 1]
            assert _lateral_error(insts[f.instance].route, after[None])[0] < 0.6
            assert sc.drivable.contains(footprint_corners(after[None], VEH)).all()


def test_urban_routes_give_turn_commands_and_slow_down_for_turns():
    from e2e_scale.model.encoding import ACTION_INDEX
    from e2e_scale.sim.loop import route_commands

    sc = scn.world_scenario("urban", 0, 0, 0.3, 1.0, None)
    (inst,) = scn.instances(sc, 0, 1)
    route = inst.route
    assert route.turns, "a random route through a grid turns"
    start, end, angle = route.turns[0]
    assert 30 < abs(angle) < 150
    bins = (0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0)
    far, near, after = start - 200.0, start - 25.0, end + 1.0
    enc = route_commands([route] * 3, np.array([far, near, after]), np.full(3, 10.0), bins)
    turn_col = len(bins) + ACTION_INDEX["turn"]
    assert enc[1, turn_col] == 1 and enc[1, 2] == 1  # 25 m ahead: the [20, 30) bin
    assert np.sin(np.radians(angle)) == pytest.approx(enc[1, -2], abs=1e-6)
    if not any(s0 - 1.0 <= after + 30.0 and e0 > after for s0, e0, _a in route.turns):
        assert enc[2, turn_col] == 0  # past the turn and none close: lane keeping
    assert enc[0, turn_col] == 0 or any(abs(s0 - far) < 30 for s0, _e, _a in route.turns)
    mid = 0.5 * (start + end)
    assert route.speed_at(np.array(mid), sc.speed_mps) < 0.6 * sc.speed_mps  # slow in the turn


def test_oracle_drives_the_urban_grid_without_failure():
    """Random routes through a street grid, tight right turns included: no failure, no timeout."""
    sc = scn.world_scenario("urban", 0, 0, 0.4, 1.2, None)
    insts = scn.instances(sc, 0, 6)
    tight = [a for inst in insts for s0, _e, a in inst.route.turns if a < -60 and s0 < 1200]
    assert len(tight) >= 3  # the drives take the grid's 6.7 m right turns
    res = run_loop([sc], insts, OraclePolicy(), VEH, GAINS, LoopSettings())
    assert not res.failures and res.timeouts == 0 and (res.distance_m >= 1200).all()
    # the gaps between junction lanes count as road, the blocks between the streets do not
    g = sc.drivable.geometry
    holes = [shapely.Polygon(h).area for p in getattr(g, "geoms", [g]) for h in p.interiors]
    assert holes and min(holes) > 1000.0  # only the blocks are left as holes
    block = shapely.Polygon(
        max((h for p in getattr(g, "geoms", [g]) for h in p.interiors), key=lambda h: shapely.Polygon(h).area)
    )
    inside = np.array(block.representative_point().coords)
    assert not sc.drivable.contains(inside).any()


def test_mdbf_and_its_poisson_interval():
    m = mdbf(10.0, 4, 0.95)
    assert m["estimate"] == pytest.approx(2.5)
    # Garwood interval of 4 events: rate in [1.0899, 10.2416]
    assert m["lower"] == pytest.approx(10.0 / 10.2416, rel=1e-3)
    assert m["upper"] == pytest.approx(10.0 / 1.0899, rel=1e-3)
    none = mdbf(6.0, 0, 0.95)
    assert none["estimate"] is None and none["upper"] is None
    assert none["lower"] == pytest.approx(6.0 / 2.9957, rel=1e-3)  # -ln(0.05)
    assert none["text"].startswith("no failure in 6.00 km")
    assert mdbf(6.0, 0, 0.5)["lower"] > none["lower"]
    with pytest.raises(ValueError):
        mdbf(1.0, 1, 1.5)


def test_bad_inputs_are_one_line_errors(highway):
    with pytest.raises(UserError, match="closed-loop scenario empty: the map has no drivable area"):
        DrivableArea([], "empty")
    scs, insts = highway

    class NaNPolicy(OraclePolicy):
        def __call__(self, obs):
            return np.full((len(obs.poses), 15, 2), np.nan)

    with pytest.raises(UserError, match="closed-loop scenario motorway instance 0: the policy returned NaN"):
        run_loop(scs, insts[:1], NaNPolicy(), VEH, GAINS, LoopSettings())
    gains = replace(GAINS, kp=float("nan"))  # a diverged controller: NaN commands, NaN state
    with pytest.raises(UserError, match="controller diverged"):
        run_loop(scs, insts[:1], OraclePolicy(), VEH, gains, LoopSettings())


def test_model_policy_runs_through_the_rendering_loop(highway):
    """A random tiny model sees rendered frames: the loop runs, counts and records without error."""
    from e2e_scale.world.camera import camera_rig

    scs, insts = highway
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = TrajectoryModel(ModelSpec(planner_width=32, token_dim=64, heads=2))
    short = [replace(sc, length_m=60.0) for sc in scs]
    renderer = Renderer(camera_rig(["front"], 64, 24, 100, 70, 1.5, 1.0))
    res = run_loop(
        short, [insts[0], insts[2]], ModelPolicy(model), VEH, GAINS, LoopSettings(record_steps=5), renderer
    )
    assert res.steps >= 2 and len(res.frames) == 5 and res.frames[0][0].shape == (24, 64, 3)
    assert res.frames[0][0].std() > 0  # a real rendering, not a blank
    assert set(res.seconds) == {"render", "model", "controller"} and res.seconds["model"] > 0


def test_stage_build_writes_mdbf_figures_and_rollout(tmp_path):
    from e2e_scale.stages import closed_loop

    (tmp_path / "train_run").mkdir()
    trained = checkpoint(tmp_path / "train_run")
    out = tmp_path / "out"
    out.mkdir()
    cfg = loop_cfg(tmp_path)
    closed_loop.check_config(cfg)
    result = closed_loop.build(cfg, None, out, trained)
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["scenarios"]) == {"motorway", "rural", "all"}
    for m in doc["scenarios"].values():
        assert m["distance_km"] > 0 and m["lower"] > 0  # a random model: it may crawl or crash
        assert (m["estimate"] is None) == (m["failures"] == 0)
    assert doc["oracle"]["all"]["failures"] == 0 and doc["backbone"] == "rn18"
    assert result.summary["oracle_failures"] == 0
    import pandas as pd

    csv = pd.read_csv(out / "metrics.csv")
    assert {"hours", "value", "metric", "scenario", "backbone", "cameras", "seed"} <= set(csv.columns)
    lower = csv[(csv.metric == "mdbf_lower_km") & (csv.scenario == "all")].value.iloc[0]
    assert lower == pytest.approx(doc["scenarios"]["all"]["lower"]) and (csv.hours == 0.0625).all()
    assert doc["failures"] == doc["scenarios"]["all"]["failures"] and doc["recovery"] is False
    assert doc["mdbf_lower_km"] == doc["scenarios"]["all"]["lower"]
    assert {"hours", "seed", "cameras", "backbone"} <= set(doc)
    files = ("failures.csv", "failures.png", "rollout.gif", "rollout.mp4", "rollout.png", "diagnosis.png")
    for f in files:
        assert (out / f).stat().st_size > 0, f
    diag = json.loads((out / "diagnosis.json").read_text())
    assert diag.keys() == doc["diagnosis"].keys() and {"model", "oracle"} <= {
        c["policy"] for c in diag["curves"]
    }
    assert sum(diag["failure_sides"].values()) == doc["failures"]
    assert diag["curvature"]["path"]["frames"] > 0 and len(diag["oracle_sweep"]) == 1
    assert [r["offset_m"] for r in diag["offset_response"]] == [-1.0, -0.5, 0.0, 0.5, 1.0] * 2
    assert "curvature_slope" in result.summary and "return_gain_3s" in result.summary


def test_stage_rejects_mismatched_checkpoint_and_unknown_backend(tmp_path):
    from e2e_scale.stages import closed_loop

    (tmp_path / "run").mkdir()
    trained = checkpoint(tmp_path / "run", cameras=("front", "left", "right"))
    with pytest.raises(
        UserError, match=r"closed-loop test-0.0625h-rn18-front-s0: the checkpoint has .*cameras"
    ):
        closed_loop.build(loop_cfg(tmp_path), None, tmp_path, trained)
    with pytest.raises(
        UserError, match=r"closed_loop\.sim=carla: .*closed_loop/sim=<name> \(world, highway_env\)"
    ):
        closed_loop.check_config(loop_cfg(tmp_path, "closed_loop.sim=carla"))
    with pytest.raises(UserError, match=r"closed_loop\.scenarios"):
        closed_loop.check_config(loop_cfg(tmp_path, "closed_loop.scenarios=[moon]"))
    with pytest.raises(UserError, match=r"highway-env.s roads: closed_loop/sim=highway_env"):
        closed_loop.check_config(loop_cfg(tmp_path, "closed_loop.scenarios=[circuit]"))


def test_highway_env_settings_key_only_highway_env_runs(tmp_path):
    from e2e_scale.stages.registry import artifact_for

    def key(*extra):
        return artifact_for("closed-loop", loop_cfg(tmp_path, *extra)).key

    he = ("closed_loop/sim=highway_env",)
    assert key(*he) != key(*he, "closed_loop.sim.vehicles=3") and key(*he) != key()
    assert key() == key("closed_loop/sim=world")


@pytest.mark.slow
def test_cli_trains_then_drives_a_tiny_checkpoint(tmp_path_factory):
    """generate -> ... -> train (a few steps) -> closed-loop through the CLI and the artifact store."""
    from _train_helpers import TINY_ARGS, tiny_world
    from e2e_scale.cli import main

    gen = tiny_world(tmp_path_factory)
    root, common = next(gen)
    try:
        args = [*common, *TINY_ARGS, "train.max_steps=2"]
        loop_args = ["closed_loop.length_km=0.2", "closed_loop.instances=1", "closed_loop.ring_scale=0.3"]
        assert main(["closed-loop", *args, *loop_args]) == 3  # no trained run yet: names the command
        assert main(["train", *args]) == 0
        assert main(["closed-loop", *args, *loop_args]) == 0
        (run,) = (root / "closed-loop").glob("test-0.0625h-rn18-front-s0-*")
        doc = json.loads((run / "metrics.json").read_text())
        assert doc["hours"] == 0.0625 and doc["oracle"]["all"]["failures"] == 0
        assert (run / "rollout.gif").stat().st_size > 0 and (run / "COMPLETE").exists()
    finally:
        gen.close()


TOY_BACKEND = '''
"""A toy simulator backend: the world's rural ring only, under another name (one module, one node)."""
from dataclasses import dataclass

from e2e_scale.sim.backends import WorldSim


@dataclass
class ToySim(WorldSim):
    _target_: str = "toy_backend.ToySim"
    name: str = "toy"
    ring_scale: float = 0.3  # the toy's own setting: its ring's size [factor]

    def check(self, loop):
        pass

    def build(self, loop, vehicle):
        from e2e_scale.sim.scenarios import instances, world_scenario

        sc = world_scenario("rural", 0, 0, self.ring_scale, float(loop.length_km), None, "day", "dry")
        return [sc], instances(sc, 0, int(loop.instances)), None


SIM = ToySim  # offered as closed_loop/sim=toy
'''


def test_a_toy_backend_is_one_module_and_one_config_node(tmp_path, monkeypatch):
    """A backend added with one module and its config node drives the loop; its settings key only its runs."""
    from e2e_scale.sim.backends import SIMS
    from e2e_scale.stages import closed_loop
    from e2e_scale.stages.registry import artifact_for

    (tmp_path / "toy_backend.py").write_text(TOY_BACKEND)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert SIMS.register("toy_backend") == "toy"  # what its entry point does (tests/test_plugins.py)

    (tmp_path / "run").mkdir()
    trained = checkpoint(tmp_path / "run")
    out = tmp_path / "out"
    out.mkdir()
    cfg = loop_cfg(tmp_path, "closed_loop/sim=toy", "closed_loop.length_km=0.1")
    closed_loop.check_config(cfg)
    closed_loop.build(cfg, None, out, trained)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["sim"] == "toy" and set(doc["scenarios"]) == {"rural", "all"}
    assert doc["oracle"]["all"]["failures"] == 0
    key = artifact_for("closed-loop", cfg).key
    assert key != artifact_for("closed-loop", loop_cfg(tmp_path, "closed_loop.length_km=0.1")).key
    other = loop_cfg(
        tmp_path, "closed_loop/sim=toy", "closed_loop.length_km=0.1", "closed_loop.sim.ring_scale=0.5"
    )
    assert artifact_for("closed-loop", other).key != key
    SIMS.unregister("toy_backend")
    sys.modules.pop("toy_backend", None)


def test_the_course_is_built_and_driven_by_the_oracle_once_per_process(tmp_path, monkeypatch):
    """What does not depend on the model (scenarios, the oracle's drive and its controller sweep) is
    shared by every rung the pipeline drives on the same course; another course is built anew."""
    from e2e_scale.sim.diagnosis import DiagnosisSettings
    from e2e_scale.stages import closed_loop

    built = []
    real = closed_loop.scenarios_from_config
    monkeypatch.setattr(closed_loop, "scenarios_from_config", lambda *a: built.append(1) or real(*a))
    monkeypatch.setattr(closed_loop, "_COURSE", {})
    cfg = loop_cfg(tmp_path)
    vehicle, gains, settings = closed_loop.settings_from_config(cfg, record=True)
    first = closed_loop.course_for(cfg, vehicle, gains, settings)
    d = DiagnosisSettings(lookahead_s=[1.0], speed_factors=[1.0], probe_poses=3)
    sweep = first.oracle_sweep(d)
    assert closed_loop.course_for(loop_cfg(tmp_path), vehicle, gains, settings) is first and len(built) == 1
    assert first.oracle_sweep(d) is sweep and len(sweep) == 1 and not first.oracle.failures
    other = closed_loop.course_for(loop_cfg(tmp_path, "closed_loop.length_km=0.2"), vehicle, gains, settings)
    assert other is not first and len(built) == 2
    assert other.oracle.distance_m.sum() < first.oracle.distance_m.sum()
