"""Closed loop on highway-env (``closed_loop/sim=highway_env``): adapter, dynamics, baselines, stage."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from _closed_loop_helpers import checkpoint, loop_cfg
from e2e_scale.errors import UserError
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.loop import LoopSettings, run_loop
from e2e_scale.sim.policies import OraclePolicy, StraightPolicy
from e2e_scale.sim.vehicle import VehicleParams, footprint_corners

pytest.importorskip("highway_env", reason="highway-env is not installed: pip install -e '.[sim]'")

from e2e_scale.sim import highway as hw

VEH = VehicleParams()
SETTINGS = hw.HighwayEnvSettings(vehicles=4, straight_m=250.0, curve_radius_m=300.0)


@pytest.fixture(scope="module")
def he_world():
    """The circuit and the winding road, 0.8 km per instance, two instances each, four traffic vehicles."""
    scs = [hw.highway_env_scenario(n, SETTINGS, 0.8, 0, 2) for n in ("circuit", "winding")]
    insts = hw.highway_env_instances(scs[0], 0, 2, SETTINGS) + hw.highway_env_instances(
        scs[1], 1, 2, SETTINGS
    )
    return scs, insts


def test_adapter_turns_highway_env_lanes_into_a_lane_graph(he_world):
    scs, _insts = he_world
    circuit, winding = scs
    # the circuit: 4 segments x 3 lanes, closed (every lane has a successor), neighbours both sides
    assert len(circuit.network.lanes) == 12
    assert all(lane.next for lane in circuit.network.lanes.values())
    middle = circuit.network.lanes[hw.lane_name(("0", "1", 1))]
    assert middle.left_neighbor == hw.lane_name(("0", "1", 0))
    assert middle.right_neighbor == hw.lane_name(("0", "1", 2))
    for net in (circuit.network, winding.network):
        for lane in net.lanes.values():
            step = np.linalg.norm(np.diff(lane.center, axis=0), axis=1)
            assert step.max() <= 1.0  # trajdata's look-ups need vertices <= 1 m apart
            width = np.linalg.norm(lane.left - lane.right, axis=1)
            assert np.allclose(width, SETTINGS.lane_width_m, atol=1e-6)
            # the lane's centre line lies inside the drivable area, a point 2 lane widths off the road not
    outside = circuit.network.lanes[hw.lane_name(("0", "1", 2))].center[::50] - [0.0, 3 * 3.75]
    assert circuit.drivable.contains(middle.center[::20]).all()
    assert not circuit.drivable.contains(outside).any()
    assert len(circuit.vec_map.lanes) == 12
    # the winding road curves both ways: arcs with left and right turns
    arcs = [ln for tos in winding.sim.graph.values() for lanes in tos.values() for ln in lanes[:1]]
    turns = {bool(ln.clockwise) for ln in arcs if hasattr(ln, "clockwise")}
    assert turns == {True, False}


def test_highway_env_bicycle_gets_the_curvature_our_controller_asks_for():
    """A constant steering command for our wheelbase drives highway-env's ego on the same circle."""
    sc = hw.highway_env_scenario("straight", hw.HighwayEnvSettings(vehicles=0), 1.0, 0, 1)
    (inst,) = hw.highway_env_instances(sc, 0, 1, hw.HighwayEnvSettings(vehicles=0))
    pose = inst.route.pose_at(np.array(20.0))
    dyn = hw.HighwayEnvDynamics(
        [sc], [inst], pose[None], np.array([10.0]), VEH, hw.HighwayEnvSettings(vehicles=0)
    )
    steer = 0.05
    pts = []
    for _ in range(150):
        dyn.step(np.array([0]), np.array([steer]), np.array([0.0]), 0.1)
        pts.append(dyn.poses[0].copy())
    pts = np.array(pts)[20:]  # after the steering-rate limit has reached the angle
    radius = VEH.wheelbase_m / np.tan(steer)
    c = pose[:2] + radius * np.array([-np.sin(pose[2]), np.cos(pose[2])])
    # the centre follows the circle of that curvature; the rear-axle pose lies on a slightly smaller one
    centre = pts[:, :2] + dyn.back * np.stack([np.cos(pts[:, 2]), np.sin(pts[:, 2])], 1)
    r = np.hypot(*(centre - c).T)
    assert np.ptp(r) < 0.5 and abs(r.mean() - radius) < 0.05 * radius
    assert dyn.finite().all() and dyn.speed[0] == pytest.approx(10.0)


def test_oracle_drives_highway_env_without_failure_and_straight_fails(he_world):
    scs, insts = he_world
    dyn = hw.highway_env_dynamics(scs, insts, VEH, SETTINGS)
    res = run_loop(scs, insts, OraclePolicy(), VEH, ControllerGains(), LoopSettings(), dynamics=dyn)
    assert not res.failures and res.timeouts == 0
    assert (res.distance_m >= 800.0).all()
    for inst, path in zip(insts, res.paths, strict=True):
        d, _ = inst.route._tree.query(path[:, :2])
        assert d.max() < 0.6
        assert np.ptp(np.unwrap(path[:, 2])) > 0.5  # both roads curve
        assert scs[inst.scenario].drivable.contains(footprint_corners(path, VEH)).all()
    # traffic moved: highway-env's IDM vehicles drove on
    dyn2 = hw.HighwayEnvDynamics(
        scs, insts[:1], insts[0].route.pose_at(np.array([0.0])), [25.0], VEH, SETTINGS
    )
    before = dyn2.traffic(0).copy()
    assert len(before) == SETTINGS.vehicles
    for _ in range(10):
        dyn2.step(np.array([0]), np.zeros(1), np.zeros(1), 0.1)
    assert np.linalg.norm(dyn2.traffic(0)[:, :2] - before[:, :2], axis=1).min() > 10.0
    bad = run_loop(scs, insts, StraightPolicy(), VEH, ControllerGains(), LoopSettings(), dynamics=dyn)
    for i in range(len(insts)):
        assert bad.failures_of(i) >= 2, i


def test_missing_highway_env_is_a_one_line_error_naming_the_extra(monkeypatch, tmp_path):
    from e2e_scale.stages import closed_loop

    monkeypatch.setitem(sys.modules, "highway_env", None)  # import highway_env -> ImportError
    with pytest.raises(UserError, match=r"closed_loop/sim=highway_env: .*pip install -e '\.\[sim\]'") as err:
        closed_loop.check_config(loop_cfg(tmp_path, "closed_loop/sim=highway_env"))
    assert "\n" not in str(err.value)


def test_stage_drives_a_checkpoint_on_highway_env(tmp_path):
    from e2e_scale.stages import closed_loop

    (tmp_path / "run").mkdir()
    trained = checkpoint(tmp_path / "run")
    out = tmp_path / "out"
    out.mkdir()
    cfg = loop_cfg(
        tmp_path,
        "closed_loop/sim=highway_env",
        "closed_loop.sim.scenarios=[winding]",
        "closed_loop.sim.vehicles=2",
        "closed_loop.length_km=0.15",
    )
    closed_loop.check_config(cfg)
    result = closed_loop.build(cfg, None, out, trained)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["sim"] == "highway_env" and set(doc["scenarios"]) == {"winding", "all"}
    assert doc["oracle"]["all"]["failures"] == 0 and "collisions" in doc["scenarios"]["winding"]
    assert doc["distance_km"] > 0 and result.summary["oracle_failures"] == 0
    for f in ("rollout.gif", "rollout.mp4", "failures.png"):
        assert (out / f).stat().st_size > 0, f
    with pytest.raises(UserError, match=r"closed_loop\.sim\.scenarios"):
        closed_loop.check_config(
            loop_cfg(tmp_path, "closed_loop/sim=highway_env", "closed_loop.sim.scenarios=[moon]")
        )
