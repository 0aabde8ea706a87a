"""Closed-loop diagnosis (issue 17.3): curvature of paths, lateral offsets, failure sides, the sweep."""

from __future__ import annotations

import numpy as np
import pytest

from e2e_scale.sim import diagnosis as dg
from e2e_scale.sim import scenarios as scn
from e2e_scale.sim.controller import ControllerGains
from e2e_scale.sim.loop import Failure, LoopSettings, run_loop
from e2e_scale.sim.policies import OraclePolicy, StraightPolicy
from e2e_scale.sim.road import DrivableArea, Route
from e2e_scale.sim.vehicle import VehicleParams
from e2e_scale.training.samples import waypoint_times

VEH = VehicleParams()


def _arc(radius: float, n: int = 15, spacing: float = 2.0) -> np.ndarray:
    """(n, 2) points along a circle through the origin tangent to x (left for radius > 0)."""
    phi = np.arange(1, n + 1) * spacing / abs(radius)
    return np.stack([abs(radius) * np.sin(phi), radius * (1 - np.cos(phi))], axis=1)


def _ring(radius: float, laps: float = 1.5) -> Route:
    th = np.linspace(0, 2 * np.pi * laps, int(2 * np.pi * laps * radius))
    pts = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], axis=1)
    return Route(pts, ["r"] * len(pts))


def test_arc_curvature_is_exact_on_arcs_and_zero_on_a_line():
    paths = np.stack([_arc(500.0), _arc(-200.0), _arc(1e9)])
    k = dg.arc_curvature(paths)
    assert k == pytest.approx([1 / 500, -1 / 200, 0.0], abs=1e-7)
    # only the points within 10 m: a path that bends after 10 m reads straight there
    bent = np.concatenate([np.stack([np.arange(1, 6) * 2.0, np.zeros(5)], 1), _arc(50.0, 10)[5:]])
    assert dg.arc_curvature(bent[None], max_dist_m=10.0)[0] == pytest.approx(0.0, abs=1e-9)
    assert dg.arc_curvature(bent[None])[0] > 1e-3


def test_route_curvature_and_signed_offsets_on_a_ring():
    route = _ring(300.0)
    kappa = dg.route_curvature(route)
    assert np.median(kappa) == pytest.approx(1 / 300, rel=0.02)  # left ring: positive
    pose = route.pose_at(np.array([500.0]))[0]
    inward = pose + np.array([-np.sin(pose[2]), np.cos(pose[2]), 0.0]) * 0.8  # 0.8 m to the left
    f = dg.lateral_offsets(route, np.stack([pose, inward]))
    assert f["offset_m"].to_numpy() == pytest.approx([0.0, 0.8], abs=0.05)
    table = dg.curve_table(f.iloc[1:].assign(policy="p"))
    assert table["mean_inside_m"].iloc[0] == pytest.approx(0.8, abs=0.05)  # left of a left curve: inside


def test_failure_sides_tell_outside_from_inside():
    route = _ring(300.0)
    pose = route.pose_at(np.array([400.0]))[0]
    normal = np.array([-np.sin(pose[2]), np.cos(pose[2])])
    out_xy, in_xy = pose[:2] - 2.5 * normal, pose[:2] + 2.5 * normal
    fails = [Failure(0, "ring", 1, *out_xy, pose[2], 400.0), Failure(0, "ring", 2, *in_xy, pose[2], 400.0)]
    sides = dg.failure_sides(fails, [route])
    assert sides["side"].tolist() == ["outside", "inside"]


def test_curvature_agreement_reads_a_shrunk_prediction():
    rng = np.random.default_rng(0)
    true = rng.normal(0, 1e-3, 200)
    a = dg.curvature_agreement(0.2 * true, true)
    assert a["slope"] == pytest.approx(0.2) and a["corr"] == pytest.approx(1.0)
    assert dg.curvature_agreement(np.zeros(200), true)["slope"] == 0.0


def _circle_scenario(radius: float = 250.0, half_width: float = 2.5, speed: float = 20.0):
    route = _ring(radius, laps=1.2)
    ring = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    outer = np.stack([(radius + half_width) * np.cos(ring), radius + (radius + half_width) * np.sin(ring)], 1)
    inner = np.stack([(radius - half_width) * np.cos(ring), radius + (radius - half_width) * np.sin(ring)], 1)
    import shapely

    area = DrivableArea([np.asarray(shapely.Polygon(outer, [inner]).exterior.coords)], "ring")
    area.geometry = shapely.Polygon(outer, [inner])
    shapely.prepare(area.geometry)
    sc = scn.Scenario("ring", None, None, {}, area, speed, 1500.0)
    return [sc], [scn.Instance(0, route)]


def test_a_straight_planner_leaves_on_the_outside_and_the_oracle_stays_central():
    scs, insts = _circle_scenario()
    g, st = ControllerGains(), LoopSettings()
    straight = run_loop(scs, insts, StraightPolicy(), VEH, g, st)
    oracle = run_loop(scs, insts, OraclePolicy(), VEH, g, st)
    assert straight.failures and not oracle.failures
    sides = dg.failure_sides(straight.failures, [i.route for i in insts])
    assert (sides["side"] == "outside").all()
    off = dg.driven_offsets(oracle, insts, "oracle")
    assert off["offset_m"].abs().quantile(0.95) < 0.2
    table = dg.curve_table(dg.driven_offsets(straight, insts, "straight"))
    assert (table["mean_inside_m"] < 0).all()  # too straight: towards the outside


def test_shadow_policy_pairs_the_oracle_with_an_observer_on_the_same_frames():
    scs, insts = _circle_scenario()
    shadow = dg.ShadowPolicy(OraclePolicy(), StraightPolicy(), every=4)
    shadow.needs_images = False  # neither policy looks; the loop then needs no renderer
    res = run_loop(scs, insts, shadow, VEH, ControllerGains(), LoopSettings())
    true, pred, speed = shadow.pairs()
    assert not res.failures and len(true) == len(pred) == len(speed) > 10
    assert true.shape[1:] == (len(waypoint_times()), 2)
    a = dg.curvature_agreement(dg.arc_curvature(pred), dg.arc_curvature(true))
    assert a["slope"] == pytest.approx(0.0, abs=1e-9)  # the straight planner carries no curvature
    assert np.median(dg.arc_curvature(true)) == pytest.approx(1 / 250, rel=0.05)


def test_controller_sweep_gives_a_row_per_lookahead_and_speed():
    scs, insts = _circle_scenario()
    scs[0].length_m = 300.0
    t = dg.controller_sweep(
        scs, insts, OraclePolicy(), VEH, ControllerGains(), LoopSettings(), [0.5, 2.0], [1.0, 1.5]
    )
    assert len(t) == 4 and set(t["speed_factor"]) == {1.0, 1.5}
    assert (t["failures"] == 0).all() and (t["distance_km"] > 0.25).all()
    # a longer look-ahead cuts the constant-curvature ring's corner no less than a short one
    one = t[t["speed_factor"] == 1.0].set_index("lookahead_s")
    assert one.loc[2.0, "mean_abs_offset_m"] >= one.loc[0.5, "mean_abs_offset_m"] - 0.01


def test_closed_loop_rings_default_to_the_world_ring_size(tmp_path):
    from hydra import compose, initialize_config_dir

    from e2e_scale.config import CONFIG_DIR
    from e2e_scale.stages import closed_loop

    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("closed-loop", overrides=["profile=demo", f"paths.root={tmp_path}"])
        pinned = compose("closed-loop", overrides=["profile=demo", "closed_loop.ring_scale=0.4"])
    assert cfg.closed_loop.ring_scale is None
    assert closed_loop.loop_config(cfg).ring_scale == cfg.world.ring_scale
    assert closed_loop.loop_config(pinned).ring_scale == 0.4
    assert cfg.closed_loop.diagnosis.enabled is True  # the diagnosis runs by default


def test_report_shows_the_diagnosis_of_the_driven_run(tmp_path_factory):
    from _study_helpers import tiny_study_once
    from e2e_scale.cli import main

    root, args, _ = tiny_study_once(tmp_path_factory)
    assert main(["report", *args]) == 0
    md = (root / "report" / "report.md").read_text()
    section = md[md.index("### 6b. Closed-loop diagnosis") :]
    assert md.index("## 6. Closed loop") < md.index("### 6b.") < md.index("## 7. Hardware")
    assert "| failures out / in / straight" in section and "return gain" in section
    assert "towards inside [m]" in section and "speed x1" in section
    assert "diagnosis.png" in section


def test_a_damped_oracle_fails_more_the_straighter_it_plans():
    scs, insts = _circle_scenario(radius=250.0, half_width=2.0)
    scs[0].length_m = 600.0
    t = dg.mdbf_by_slope(scs, insts, VEH, ControllerGains(), LoopSettings(), [0.0, 0.5, 1.0])
    fails = t.set_index("slope")["failures"]
    assert fails[1.0] == 0 and fails[0.0] > 0 and fails[0.0] >= fails[0.5]


def test_separation_needs_the_ratio_and_disjoint_intervals():
    from e2e_scale.sim.mdbf import mdbf, separation

    small = mdbf(4.0, 60)  # the demo's 1/16 h rung: MDBF 0.067 km [0.051, 0.086]
    assert separation(small, mdbf(4.0, 50))["met"] is False  # 1.2x, overlapping
    s = separation(small, mdbf(4.0, 10))  # 6x: [0.21, 0.74] km, disjoint
    assert s["met"] and s["disjoint"] and s["ratio"] == pytest.approx(6.0)
    close = separation(mdbf(1.0, 3), mdbf(1.0, 1))  # 3x, but three failures vs one overlap
    assert close["ratio"] == pytest.approx(3.0) and not close["disjoint"] and not close["met"]
    none = separation(small, mdbf(4.0, 0))  # no failure in 4 km: MDBF >= 1.34 km
    assert none["met"] and none["ratio_is_lower_bound"]


def test_seeds_pool_as_one_poisson_count():
    from e2e_scale.sim.mdbf import mdbf, pooled

    both = pooled([2.0, 2.0], [3, 5])
    assert both == mdbf(4.0, 8) and both["estimate"] == 0.5
    assert pooled([2.0, 2.0], [0, 0])["estimate"] is None  # no failure in either: still a lower bound


def test_the_curve_reads_improvement_plateau_and_regression_by_the_intervals():
    """Issue #30's seed-0 curve on the EPYC: MDBF ~0.06 km up to 1 h, 0.40 at 2 h, 0.10 at 8 h (2 km a rung,
    as its intervals imply): the best rung separates, but the 8 h rung regresses beyond the intervals."""
    from e2e_scale.sim.mdbf import mdbf, read_curve, step_verdict

    ladder = {
        0.5: mdbf(2.0, 33),
        1.0: mdbf(2.0, 17),
        2.0: mdbf(2.0, 5),
        4.0: mdbf(2.0, 10),
        8.0: mdbf(2.0, 20),
    }
    read = read_curve(list(ladder.items()))
    assert read["best_hours"] == 2.0 and read["separation"]["met"]  # 6.6x, disjoint
    assert read["regressions"] == [8.0] and not read["holds"]
    assert [v for *_, v in read["steps"]] == ["plateau"] * 4  # neighbours overlap; 8 h vs the best does not
    assert step_verdict(mdbf(2.0, 40), mdbf(2.0, 5)) == "improvement"
    # the paper's reading (§6.3): improving, then holding at a plateau within the intervals: the curve holds
    paper = read_curve([(1.0, mdbf(2.0, 40)), (2.0, mdbf(2.0, 8)), (4.0, mdbf(2.0, 6)), (8.0, mdbf(2.0, 7))])
    assert paper["holds"] and paper["regressions"] == [] and paper["best_hours"] == 4.0
    flat = read_curve([(1.0, mdbf(2.0, 10)), (8.0, mdbf(2.0, 9))])
    assert flat["separation"] is not None and not flat["separation"]["met"] and not flat["holds"]
    assert read_curve([(1.0, mdbf(2.0, 3))])["separation"] is None


def test_the_report_pools_each_rungs_seeds_and_says_how_the_curve_reads(tmp_path):
    import pandas as pd

    from e2e_scale.report.closed_loop_curve import curve_section, pooled_mdbf
    from e2e_scale.report.writer import Writer

    rows = [
        {"hours": h, "backbone": "rn18", "cameras": 1, "seed": seed, "scenario": sc, "distance_km": 1.0}
        | {"failures": f, "confidence": 0.95}
        for h, fails in ((0.5, (20, 16)), (2.0, (1, 2)), (8.0, (2, 1)))
        for seed, f in enumerate(fails)
        for sc in ("all", "motorway")
    ]
    pool = pooled_mdbf(pd.DataFrame(rows))
    assert pool["failures"].tolist() == [36, 3, 3] and pool["distance_km"].tolist() == [2.0, 2.0, 2.0]
    assert pool["seeds"].tolist() == [2, 2, 2]
    w = Writer(tmp_path, 80, None)
    curve_section(w, pd.DataFrame(rows))
    text = w.doc.markdown()
    assert "the curve holds" in text and "12.00x the smallest" in text and "improvement" in text
