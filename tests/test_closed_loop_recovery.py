"""Recovery data (issue 7, beyond the paper): perturbed clips that steer back, generated and compared."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.training.samples import future_waypoints, waypoint_times
from e2e_scale.world import driving
from e2e_scale.world.network import Lane, Network


def _straight_world(length_m: float = 600.0, speed: float = 20.0):
    x = np.arange(0.0, length_m, 0.9)
    centre = np.stack([x, np.zeros_like(x)], 1)
    side = np.array([0.0, 1.75])
    lane = Lane("l", centre, centre + side, centre - side, "motorway", speed, "d")
    net = Network({"l": lane})
    return net, driving.Route(centre, np.zeros(len(x), dtype=int), ["l"])


def test_a_recovery_clip_starts_off_the_centre_and_steers_back():
    net, route = _straight_world()
    p = driving.Perturbation(offset_m=1.2, heading_rad=np.radians(3.0), settle_s=3.0)
    rng = np.random.default_rng(0)
    drive = driving.simulate_drive(net, route, 8.0, 10.0, 0.0, 0.0, rng, p)
    assert drive.y[0] == pytest.approx(1.2, abs=0.02)  # the lane centre is y = 0, left positive
    assert drive.heading[0] == pytest.approx(np.radians(3.0), abs=np.radians(0.3))
    back = np.searchsorted(drive.timestamp_s, 3.0 * drive.speed_mps[0] / drive.speed_mps.mean() + 0.3)
    assert np.abs(drive.y[back:]).max() < 0.05  # on the centre after the settling time
    assert len(drive.timestamp_s) == 80
    # the target trajectory of the first frame (what the model learns there) leads back to the centre
    i = np.array([0])
    wp = future_waypoints(drive.timestamp_s, drive.x, drive.y, drive.heading, i, waypoint_times())[0]
    c, s = np.cos(drive.heading[0]), np.sin(drive.heading[0])
    end_y = drive.y[0] + s * wp[-1, 0] + c * wp[-1, 1]  # the last waypoint, back in the map frame
    assert abs(end_y) < 0.1 and wp[-1, 1] < -1.0  # it steers right, onto the centre line
    # no perturbation: the same drive as before recovery existed (the generator's other sessions)
    plain = driving.simulate_drive(net, route, 8.0, 10.0, 0.1, 0.05, np.random.default_rng(1))
    same = driving.simulate_drive(
        net, route, 8.0, 10.0, 0.1, 0.05, np.random.default_rng(1), driving.Perturbation(0.0, 0.0, 3.0)
    )
    np.testing.assert_allclose(plain.y, same.y, atol=1e-12)


def test_recovery_clips_are_the_configured_share_of_frames_and_copy_their_parent():
    from e2e_scale.world.sessions import plan_sessions

    plans, _hubs = plan_sessions(
        0, 2.0, 4, 1, 0.4, (3.0, 9.0), {"motorway": 1.0}, {"day": 1.0}, {"dry": 1.0}, 2024
    )
    normal = sum(int(np.ceil(p.duration_s * 10 / 50)) for p in plans)
    clips = driving.plan_recovery_clips(plans, 16, normal, 0.2, 8.0, 1.0, 4.0, 3.0, seed=0)
    assert 16 * len(clips) / (normal + 16 * len(clips)) == pytest.approx(0.2, abs=0.01)
    by_id = {p.session_id: p for p in plans}
    indices = {p.index for p in plans}
    for plan, pert in clips:
        parent = by_id[plan.session_id.rsplit("-r", 1)[0]]
        assert (plan.region_index, plan.road_type, plan.road_surface) == (
            parent.region_index,
            parent.road_type,
            parent.road_surface,
        )
        assert plan.duration_s == 8.0 and plan.index not in indices
        assert 0.3 <= abs(pert.offset_m) <= 1.0 and abs(np.degrees(pert.heading_rad)) <= 4.0
    assert len({p.session_id for p, _ in clips}) == len(clips)
    assert driving.plan_recovery_clips(plans, 16, normal, 0.0, 8.0, 1.0, 4.0, 3.0, seed=0) == []


def _compose(stage: str, *overrides: str):
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose(stage, overrides=list(overrides))


def test_generate_config_plans_clips_and_keys_the_recovery_world_apart():
    from e2e_scale.stages import generate
    from e2e_scale.world.sessions import plan_sessions

    small = ["profile=test", "world.hours=0.2"]
    cfg = _compose("generate", *small, "generate.recovery=true")
    w = cfg.world
    plans, _ = plan_sessions(
        w.seed, w.hours, w.regions, w.hub_regions, w.hub_share, (1.0, 3.0), dict(w.road_type_mix),
        dict(w.daylight_mix), dict(w.surface_mix), w.year,
    )  # fmt: skip
    clips = generate.recovery_clips(cfg, plans)
    assert clips and all(p.duration_s == cfg.generate.recovery_clip_s for p, _ in clips)
    assert generate.recovery_clips(_compose("generate", *small), plans) is None
    on = registry.artifact_for("generate", cfg)
    off = registry.artifact_for("generate", _compose("generate", *small))
    assert off.key != on.key
    assert set(registry.get("generate").identity(_compose("generate", *small))[1]) == {"world", "camera"}
    with pytest.raises(UserError, match=r"generate\.recovery: need 0 < recovery_share < 1"):
        generate.recovery_clips(
            _compose("generate", *small, "generate.recovery=true", "generate.recovery_share=1"), plans
        )


@pytest.mark.slow
def test_generate_recovery_true_adds_labelled_clips(tmp_path):
    small = ["profile=test", "world.hours=0.04", "world.regions=1", "world.hub_regions=0"]
    small += ["generate.contact_sheet_frames=1", f"paths.root={tmp_path}"]
    rec_on = ["generate.recovery=true", "generate.recovery_share=0.3"]
    assert main(["generate", *small, *rec_on]) == 0
    (path,) = (tmp_path / "generate").glob("test-*")
    sessions = pd.read_parquet(path / "sessions.parquet")
    frames = pd.read_parquet(path / "frames.parquet")
    rec = sessions[sessions["recovery"]]
    assert len(rec) >= 1 and (~sessions["recovery"]).sum() >= 1
    assert rec["session_id"].str.contains("-r").all() and (rec["recovery_offset_m"].abs() >= 0.3).all()
    states = frames[frames["session_id"] == rec["session_id"].iloc[0]]["state_index"].unique()
    assert (np.diff(np.sort(states)) == 5).all()  # recovery clips are sampled densely
    summary = json.loads((path / "summary.json").read_text())["recovery"]
    assert summary["clips"] == len(rec) and 0.15 < summary["share_of_frame_states"] < 0.6
    # the recovery world is another artifact; the default world keeps the key it had before recovery existed
    on = registry.artifact_for("generate", _compose("generate", *small, *rec_on))
    off = registry.artifact_for("generate", _compose("generate", *small))
    assert on.key == path.name.rsplit("-", 1)[1] and off.key != on.key
    subset = registry.get("generate").identity(_compose("generate", *small))[1]
    assert set(subset) == {"world", "camera"}
    assert main(["validate", *small, *rec_on]) == 0  # the clips pass the data contract


def test_closed_loop_compares_a_run_with_and_without_recovery_data(tmp_path):
    from e2e_scale.stages import closed_loop

    cfg = _compose(
        "closed-loop", "profile=test", f"paths.root={tmp_path}", "dataset=0.0625h", "generate.recovery=true"
    )
    base = {"run": "r", "hours": 0.0625, "backbone": "rn18", "cameras": 1, "seed": 0, "sim": "world"}
    mine = {**base, "recovery": True, "scenarios": {"motorway": _m(8.0, 2), "all": _m(8.0, 2)}}
    note = closed_loop.write_recovery_comparison(cfg, mine, tmp_path)
    assert note["status"] == "missing" and "generate.recovery=false" in note["counterpart"]
    assert not (tmp_path / "recovery_comparison.md").exists()
    other = closed_loop.recovery_counterpart(cfg, [])
    theirs = {**base, "recovery": False, "scenarios": {"motorway": _m(8.0, 8), "all": _m(8.0, 8)}}

    other.path.mkdir(parents=True)  # a finished counterpart run (its upstream chain is not needed here)
    (other.path / "metrics.json").write_text(json.dumps(theirs))
    (other.path / "COMPLETE").write_text("")
    assert other.complete
    note = closed_loop.write_recovery_comparison(cfg, mine, tmp_path)
    assert note["status"] == "compared"
    row = {r["scenario"]: r for r in note["rows"]}["motorway"]
    assert (row["failures_without"], row["failures_with"]) == (8, 2) and row["ratio"] == pytest.approx(4.0)
    text = (tmp_path / "recovery_comparison.md").read_text()
    assert "with and without recovery data" in text and "| motorway" in text


def _m(km: float, failures: int) -> dict:
    from e2e_scale.sim.mdbf import mdbf

    return mdbf(km, failures, 0.95)
