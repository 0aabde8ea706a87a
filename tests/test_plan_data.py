"""plan-data: the plan's arithmetic on laws with known parameters (inversions checkable by hand), the
curated programme, unreachable targets, the CSV input and the stage on a fit-laws artifact."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from e2e_scale.cli import main
from e2e_scale.errors import UserError
from e2e_scale.laws import estimators
from e2e_scale.laws.plan import (
    Law,
    cluster_mix,
    curated_lp,
    greedy_hours,
    laws_from_table,
    laws_table,
    parse_target,
    plan,
)

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "fit_laws_ladder.csv"


def law(scenario: str, est: str, params: dict[str, float], jitter: float = 0.0, seed: int = 0) -> Law:
    e = estimators.get(est)
    theta = e.theta(params)
    reps = (
        theta + np.random.default_rng(seed).normal(0.0, jitter, (200, theta.size)) if jitter else theta[None]
    )
    return Law(scenario, est, theta, np.repeat(reps, 1, axis=0), 1.0)


#: turning: M1 y = 2 x^-0.5; lane keeping: M2 y = 1 + 2 x^-0.5 (floor 1)
LAWS = {
    "turning": law("turning", "M1", {"beta": 2.0, "c": -0.5}),
    "lane_keeping": law("lane_keeping", "M2", {"beta": 2.0, "c": -0.5, "eps_inf": 1.0}),
}
#: cluster 0: 10 h, 1 h of turns; cluster 1: 10 h, 5 h of turns (the pool: 30 % turning)
MIX = pd.DataFrame(
    {"cluster": [0, 1], "hours": [10.0, 10.0], "turning": [1.0, 5.0], "lane_keeping": [9.0, 5.0]}
)


def test_targets_parse_as_fractions_or_percentages():
    assert parse_target("turning", "-5%") == pytest.approx(-0.05)
    assert parse_target("turning", -0.05) == pytest.approx(-0.05)
    for bad in ("0.05", "-100%", "five", 0.0):
        with pytest.raises(UserError, match=r"plan_data\.targets\.turning"):
            parse_target("turning", bad)


def test_natural_hours_invert_the_laws_by_hand():
    # M1: x* = x0 (1 + t)^(1/c) = 20 * 0.95^-2; M2 at x0 = 100: 1 + 2 x^-0.5 = 0.95 * 1.2 -> x = 1 / 0.07^2
    r = plan(LAWS, {"turning": -0.05}, None, 20.0)
    assert r.targets.loc[0, "natural_hours"] == pytest.approx(20.0 * 0.95**-2 - 20.0)
    r = plan(LAWS, {"lane_keeping": -0.05}, None, 100.0)
    assert r.targets.loc[0, "natural_hours"] == pytest.approx(1.0 / 0.07**2 - 100.0)
    assert r.targets.loc[0, "current_value"] == pytest.approx(1.2)
    assert "curated_hours" not in r.targets  # no composition: the natural mix only


def test_curated_hours_take_the_turn_rich_cluster_first():
    need = 0.3 * (20.0 * 0.95**-2 - 20.0)  # turn hours the natural plan adds
    r = plan(LAWS, {"turning": -0.05}, MIX, 20.0)
    row = r.targets.iloc[0]
    assert row["curated_hours"] == pytest.approx(need / 0.5)  # every hour like cluster 1 (50 % turns)
    assert row["best_cluster"] == 1 and row["pool_share"] == pytest.approx(0.3)
    # capacity 0.12: 1.2 h like cluster 1 (0.6 h of turns), the rest like cluster 0 (10 % turns)
    capped = plan(LAWS, {"turning": -0.05}, MIX, 20.0, capacity=0.12).targets.iloc[0]
    assert capped["curated_hours"] == pytest.approx(1.2 + (need - 0.6) / 0.1)
    # capacity 0.1: at most 0.6 h of turns exist in both clusters together
    assert math.isinf(
        plan(LAWS, {"turning": -0.05}, MIX, 20.0, capacity=0.1).targets.iloc[0]["curated_hours"]
    )
    assert "like cluster 1" in r.lines[0] and "at the natural mix" in r.lines[0]


def test_greedy_and_linear_programme_agree_and_meet_every_demand():
    comp = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    cap = np.full(3, np.inf)
    h = curated_lp(np.array([2.0, 3.0]), comp, cap)
    assert (
        h is not None and h.sum() == pytest.approx(5.0) and np.all(comp.T @ h >= np.array([2.0, 3.0]) - 1e-9)
    )
    one = curated_lp(np.array([2.0]), comp[:, :1], np.array([1.0, 1.0, 10.0]))
    assert one.sum() == pytest.approx(
        greedy_hours(np.array([2.0]), comp[:, 0], np.array([1.0, 1.0, 10.0]))[0]
    )
    assert curated_lp(np.array([2.0, 3.0]), comp, np.ones(3)) is None  # 2.5 h of each at most


def test_combined_plan_is_no_longer_than_the_longest_natural_target_and_reports_gains():
    r = plan(LAWS, {"turning": -0.05, "lane_keeping": -0.01}, MIX, 20.0)
    nat = r.targets["natural_hours"].max()
    assert r.combined["natural_hours"] == pytest.approx(nat)
    assert r.combined["curated_hours"] >= r.targets["curated_hours"].max() - 1e-9
    g = r.gains.set_index("scenario")
    assert g.loc["turning", "curated_gain"] == pytest.approx(-0.05, abs=1e-6)  # the binding target is met
    assert g.loc["lane_keeping", "curated_gain"] <= -0.01 + 1e-9
    assert g.loc["turning", "natural_gain"] <= -0.05 + 1e-9


def test_intervals_come_from_the_replicates():
    exact = plan(LAWS, {"turning": -0.05}, MIX, 20.0).targets.iloc[0]  # one replicate equal to the point
    assert exact["natural_lo"] == pytest.approx(exact["natural_hours"])
    noisy = {"turning": law("turning", "M1", {"beta": 2.0, "c": -0.5}, jitter=0.05)}
    row = plan(noisy, {"turning": -0.05}, MIX, 20.0).targets.iloc[0]
    assert row["natural_lo"] < row["natural_hours"] < row["natural_hi"]
    assert row["curated_lo"] < row["curated_hours"] < row["curated_hi"]


def test_unreachable_target_is_one_line_naming_action_target_and_floor():
    # lane keeping at x0 = 100: 1.2, floor 1.0: at most -16.7 %
    with pytest.raises(UserError, match="unreachable below eps_inf") as err:
        plan(LAWS, {"lane_keeping": -0.2}, MIX, 100.0)
    msg = str(err.value)
    assert "\n" not in msg and "lane_keeping" in msg and "-20.0%" in msg and "levels off at 1 m" in msg
    assert "-16.7%" in msg
    # above the floor, but a law this flat needs more hours than a float holds: out of reach
    flat = {"turning": law("turning", "M2", {"beta": 1.0, "c": -1e-5, "eps_inf": 1.0})}
    with pytest.raises(UserError, match="out of reach: the turning law"):
        plan(flat, {"turning": -0.05}, MIX, 100.0)
    noted = plan(LAWS, {"lane_keeping": -0.2, "turning": -0.05}, MIX, 100.0, unreachable="note")
    assert list(noted.targets["status"]) == ["unreachable", "planned"]
    with pytest.raises(UserError, match="no fitted law"):
        plan(LAWS, {"lane_change": -0.05}, MIX, 100.0)
    noted = plan(LAWS, {"lane_change": -0.05, "turning": -0.05}, MIX, 100.0, unreachable="note")
    assert list(noted.targets["status"]) == ["no law", "planned"] and "no fitted law" in noted.lines[0]


def test_laws_table_round_trips_with_replicates():
    noisy = {"turning": law("turning", "M1", {"beta": 2.0, "c": -0.5}, jitter=0.05)}
    group, back = laws_from_table(laws_table(noisy, "rn18-1cam"))
    assert group == "rn18-1cam"
    np.testing.assert_allclose(back["turning"].theta, noisy["turning"].theta)
    np.testing.assert_allclose(back["turning"].replicates, noisy["turning"].replicates)


def test_cluster_mix_shares_session_hours_by_labelled_actions():
    sessions = pd.DataFrame(
        {
            "session_id": ["a", "b", "c"],
            "cluster": [0, 0, 1],
            "split": ["train", "train", "val"],
            "hours": [1.0, 2.0, 5.0],
        }
    )
    labels = pd.DataFrame(
        {
            "session_id": ["a", "a", "a", "a", "b", "b", "c"],
            "status": ["labelled", "labelled", "labelled", "unlabelled", "labelled", "labelled", "labelled"],
            "action": ["turn", "lane_keep", "lane_keep", "turn", "lane_change_left", "lane_keep", "turn"],
        }
    )
    mix = cluster_mix(labels, sessions, ["lane_keeping", "lane_change", "turning"]).set_index("cluster")
    assert list(mix.index) == [0]  # the val session is not in the train pool
    assert mix.loc[0, "hours"] == pytest.approx(3.0)
    assert mix.loc[0, "turning"] == pytest.approx(1.0 / 3.0)
    assert mix.loc[0, "lane_keeping"] == pytest.approx(2.0 / 3.0 + 1.0)
    assert mix.loc[0, "lane_change"] == pytest.approx(1.0)


def test_stage_on_a_laws_csv_and_its_unreachable_error(tmp_path, capsys):
    laws_csv, clusters_csv = tmp_path / "laws.csv", tmp_path / "clusters.csv"
    laws_table(LAWS, "team").to_csv(laws_csv, index=False)
    MIX.to_csv(clusters_csv, index=False)
    common = [
        f"plan_data.laws_csv={laws_csv}",
        f"paths.root={tmp_path / 'out'}",
        "plan_data.current_hours=20",
    ]
    assert (
        main(
            [
                "plan-data",
                *common,
                f"plan_data.clusters_csv={clusters_csv}",
                "plan_data.targets.turning=-5%",
                "plan_data.targets.lane_change=null",
            ]
        )
        == 0
    )
    (art,) = (tmp_path / "out" / "plan-data").glob("laws-*")
    table = pd.read_csv(art / "plan.csv")
    assert table.loc[0, "natural_hours"] == pytest.approx(20.0 * 0.95**-2 - 20.0)
    assert table.loc[0, "curated_hours"] == pytest.approx(0.3 * (20.0 * 0.95**-2 - 20.0) / 0.5)
    md = (art / "plan.md").read_text()
    assert "turning -5.0%:" in md and "untested" in md
    assert (art / "figures" / "plan.png").is_file()
    capsys.readouterr()
    code = main(
        [
            "plan-data",
            *common,
            "plan_data.on_unreachable=error",  # the demo profile (the default) notes it instead
            "plan_data.targets.lane_keeping=-0.9",
            "plan_data.targets.turning=null",
            "plan_data.targets.lane_change=null",
            "plan_data.current_hours=100",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unreachable below eps_inf" in err and "lane_keeping" in err


def test_the_report_shows_the_plan_after_the_laws(tmp_path):
    from e2e_scale import study
    from e2e_scale.report.plan_data import plan_data_section
    from e2e_scale.report.writer import Commands, Writer

    laws_csv, clusters_csv = tmp_path / "laws.csv", tmp_path / "clusters.csv"
    laws_table(LAWS, "team").to_csv(laws_csv, index=False)
    MIX.to_csv(clusters_csv, index=False)
    args = [
        "profile=test",
        f"paths.root={tmp_path / 'out'}",
        f"plan_data.laws_csv={laws_csv}",
        f"plan_data.clusters_csv={clusters_csv}",
        "plan_data.current_hours=20",
        "plan_data.targets.lane_change=null",
    ]
    assert "plan-data" not in study.load(args).optional  # pipeline.plan_data is off by default
    found = study.load([*args, "pipeline.plan_data=true"])
    assert not found.optional["plan-data"].complete
    assert main(["plan-data", *args]) == 0
    found = study.load([*args, "pipeline.plan_data=true"])
    assert found.optional["plan-data"].complete
    w = Writer(tmp_path / "report", 60, Commands("e2e-scale report", "e2e-scale pipeline"))
    plan_data_section(w, found)
    md = w.doc.markdown()
    assert "Data-collection plan" in md and "turning -5.0%:" in md and "like cluster 1" in md
    assert "untested" in md and "plan-data-plan.png" in md


@pytest.mark.slow
def test_stage_on_a_fit_laws_artifact_uses_its_bootstrap(tmp_path):
    args = [
        f"fit_laws.input={EXAMPLE}",
        f"paths.root={tmp_path}",
        "fit_laws.bootstrap.replicates=20",
        "fit_laws.figures=false",
    ]
    assert main(["fit-laws", *args]) == 0
    argv = [
        "plan-data",
        *args,
        "plan_data.targets={lane_change: -0.005, turning: -0.02}",
        "plan_data.current_hours=1024",
    ]
    assert main(argv) == 0
    (art,) = (tmp_path / "plan-data").glob("demo-plan-*")
    table = pd.read_csv(art / "plan.csv").set_index("scenario")
    assert (table["natural_lo"] <= table["natural_hours"]).all() and (
        table["natural_hours"] <= table["natural_hi"]
    ).all()
    laws = pd.read_csv(art / "laws.csv")
    assert laws["replicate"].notna().groupby(laws["scenario"]).sum().min() >= 10  # refitted replicates
    # the same replicates as fit-laws' Table 2: their percentile interval of c is Table 2's
    from e2e_scale.laws.bootstrap import interval

    table2 = pd.read_csv(next((tmp_path / "fit-laws").glob("*/tables/table2.csv")))
    row = table2[(table2["group"] == "rn18-1cam") & (table2["scenario"] == "turning")].iloc[0]
    reps = laws[(laws["scenario"] == "turning") & laws["replicate"].notna()]
    assert interval(reps["c"].to_numpy(), 0.95) == pytest.approx((row["c_lo"], row["c_hi"]), rel=1e-6)


def test_curated_rung_takes_the_turn_richest_train_clusters_first():
    from e2e_scale.laws.curate import curated_rung, prediction_error, rung_predictions

    sessions = pd.DataFrame(
        {
            "session_id": ["a", "b", "c", "d", "e"],
            "cluster": [0, 0, 1, 1, 2],
            "split": ["train", "train", "train", "train", "test"],
            "hours": [1.0, 1.0, 1.0, 1.0, 1.0],
        }
    )
    # cluster 1 turns half the time (session d always), cluster 0 never; the test session always turns
    labels = pd.DataFrame(
        {
            "session_id": ["a", "b", "c", "c", "d", "e"],
            "status": ["labelled"] * 6,
            "action": ["lane_keep", "lane_keep", "lane_keep", "lane_keep", "turn", "turn"],
        }
    )
    rung = curated_rung(sessions, labels, "turning", 1.5)
    assert list(rung["session_id"]) == ["d", "c"]  # the richest cluster first, its richest session first
    assert rung["turning"].sum() == pytest.approx(1.0) and "e" not in set(rung["session_id"])
    assert list(curated_rung(sessions, labels, "turning", 1.0)["session_id"]) == ["d"]
    with pytest.raises(UserError, match="train pool holds 4 h"):
        curated_rung(sessions, labels, "turning", 5.0)
    # turning M1 2 x^-0.5, pool share 0.25: 1 h of turns counts as 4 h at the natural mix
    p = rung_predictions(LAWS["turning"], 2.0, 1.0, 0.25)
    assert p["own_hours"] == pytest.approx(2.0 * 4.0**-0.5) and p["total_hours"] == pytest.approx(
        2.0 * 2.0**-0.5
    )
    e = prediction_error(np.array([0.9, 1.1]), 1.05)
    assert e["relative_error"] == pytest.approx(0.05) and e["within_seeds"]


@pytest.mark.slow
def test_stage_on_the_tiny_study_reads_the_pool_mix_and_the_laws(tmp_path_factory):
    from _study_helpers import tiny_study_once

    root, args, _ = tiny_study_once(tmp_path_factory)
    argv = ["plan-data", *args, "plan_data.on_unreachable=note", "plan_data.targets.turning=-1%"]
    assert main(argv) == 0
    (art,) = (root / "plan-data").glob("*-plan-*")
    table = pd.read_csv(art / "plan.csv")
    assert set(table["scenario"]) == {"lane_change", "turning"}
    assert set(table["status"]) <= {"planned", "unreachable", "no law"}
    planned = table[table["status"] == "planned"]
    if len(planned):  # the study's clusters give the curated plan
        assert planned["curated_hours"].notna().all()
    laws = pd.read_csv(art / "laws.csv")
    assert laws["replicate"].notna().any()  # fit-laws' bootstrap, refitted
    assert "untested" in (art / "plan.md").read_text()


def test_pipeline_switch_puts_plan_data_after_the_laws(tmp_path):
    from e2e_scale.stages.dag import study_steps
    from e2e_scale.study import compose

    args = ["profile=test", f"paths.root={tmp_path}"]
    assert "plan-data" not in [s.stage for s in study_steps(compose(args, "pipeline"), args)]
    on = [*args, "pipeline.plan_data=true"]
    stages = [s.stage for s in study_steps(compose(on, "pipeline"), on)]
    assert stages.index("fit-laws") < stages.index("plan-data") < stages.index("report")
    demo = compose(["profile=demo", f"paths.root={tmp_path}"], "pipeline")
    assert demo.pipeline.plan_data and demo.plan_data.on_unreachable == "note"


def test_clusters_are_described_by_their_mix_and_road_type():
    from e2e_scale.laws.plan_output import describe_clusters

    clusters = pd.DataFrame(
        {"cluster": [0, 1], "road_type:urban": [0.8, 0.1], "road_type:motorway": [0.2, 0.9]}
    )
    words = describe_clusters(clusters, MIX)
    assert words == {
        0: "10% turning, 90% lane_keeping; mostly urban",
        1: "50% turning, 50% lane_keeping; mostly motorway",
    }


# ------------------------------------------------------------- the held-out test of the plan's assumption


def test_curated_segments_are_whole_train_sessions_of_the_turn_richest_clusters():
    from e2e_scale.geo.ladder import Rung, Units
    from e2e_scale.laws.curate import curated_segments

    # the split's train sessions (session code = row); val/test sessions are not in the train pool at all
    train = pd.DataFrame(
        {"session_id": ["a", "b", "c", "d"], "cluster": [0, 0, 1, 1], "split": "train", "hours": 1.0}
    )
    code = pd.Index(train["session_id"])
    # one unit per session: 10 states each, global positions 0-39, state_index 100 + position
    whole = Units(np.arange(4), np.arange(4) * 10, np.arange(1, 5) * 10, np.ones(4), np.zeros((4, 1)))
    state_index = np.arange(40, dtype=np.int32) + 100
    labels = pd.DataFrame(
        {
            "session_id": ["a", "b", "c", "d", "d", "held"],
            "status": "labelled",
            "action": ["lane_keep", "lane_keep", "turn", "turn", "lane_keep", "turn"],
        }
    )
    table = pd.DataFrame({"unit": [0, 1], "session": [0, 1], "start": [0, 10], "end": [10, 20], "hours": 1.0})
    natural = Rung("2h", 2.0, 2.0, table, np.zeros(1))
    seg, info = curated_segments(train, code, labels, whole, state_index, natural, "2h", "turning")
    assert list(seg["session_id"]) == ["c", "d"] and set(seg["cluster"]) == {1}  # cluster 1: 75 % turns
    assert list(seg["start_state"]) == [120, 130] and list(seg["end_state"]) == [130, 140]  # whole sessions
    assert info["name"] == "2h-turning" and info["hours"] == pytest.approx(2.0)
    assert info["action_hours"] == pytest.approx(1.5) and info["natural_action_hours"] == pytest.approx(0.0)
    assert info["pool_action_share"] == pytest.approx(1.5 / 4)
    assert "held" not in set(seg["session_id"])


def test_curated_rung_names_parse_and_train_with_their_rungs_schedule():
    from e2e_scale.laws.curate import base_rung, curated_name, parse_curated

    assert curated_name("4h", "turning") == "4h-turning"
    assert parse_curated("4h-turning") == ("4h", "turning")
    assert parse_curated("0.0625h-lane_change") == ("0.0625h", "lane_change")
    assert parse_curated("4h") is None and parse_curated("my-data") is None and parse_curated(None) is None
    assert base_rung("4h-turning") == "4h" and base_rung("16h") == "16h"


def test_curated_rungs_enter_make_splits_key_only_when_asked_for(tmp_path):
    from e2e_scale.stages import registry
    from e2e_scale.stages.make_splits import check_config
    from e2e_scale.stages.train import epochs
    from e2e_scale.study import compose

    stage = registry.get("make-splits")
    plain = compose(["profile=demo", f"paths.root={tmp_path}"], "make-splits")

    def with_(**keys: object):
        cfg = plain.copy()
        for key, value in keys.items():
            OmegaConf.update(cfg, key.replace("__", "."), value)
        return cfg

    _, subset = stage.identity(plain)
    assert "curated" not in subset["ladder"]  # the ladder's key as it was before curated rungs
    assert stage.upstream(plain) == ["split"]
    named = with_(dataset__name="4h-turning")
    assert stage.identity(named)[1]["ladder"]["curated"] == [["4h", "turning"]]
    assert "label" in stage.upstream(named)
    listed = with_(ladder__curated=[{"scenario": "turning", "rung": "2h"}])
    assert stage.identity(listed)[1]["ladder"]["curated"] == [["2h", "turning"]]
    with pytest.raises(UserError, match="3h-turning matches no rung"):
        check_config(with_(dataset__name="3h-turning"))
    with pytest.raises(UserError, match="unknown action type 'flying'"):
        check_config(with_(dataset__name="4h-flying"))
    # the curated rung trains with the schedule of the natural rung of its hours
    sizes = check_config(named)
    assert (
        epochs(named, sizes)
        == epochs(with_(dataset__name="4h"), sizes)
        < epochs(with_(dataset__name="1h"), sizes)
    )


def test_verdict_follows_own_hours_total_hours_or_falls_back():
    from e2e_scale.laws.curate import Measured, verdict

    nan = np.full(2, np.nan)
    pred = {"own_hours": 1.50, "total_hours": 1.80}
    held = verdict(
        "turning", "4h", pred, Measured(np.array([1.45, 1.55]), np.array([1.3, 1.4]), np.array([1.6, 1.7]))
    )
    assert held.follows == "own_hours" and held.within and held.holds
    assert held.prediction_error == pytest.approx(0.0) and "The assumption held" in held.line
    # closer to own hours but outside the interval (seeds' range where no seed has one): the miss, fallback
    missed = verdict("turning", "4h", pred, Measured(np.array([1.60, 1.62]), nan, nan))
    assert missed.follows == "own_hours" and not missed.within and not missed.holds
    assert "missed" in missed.line and "falls back to the natural mix" in missed.line
    failed = verdict(
        "turning", "4h", pred, Measured(np.array([1.78, 1.84]), np.array([1.6, 1.7]), np.array([2.0, 2.1]))
    )
    assert failed.follows == "total_hours" and not failed.within and not failed.holds  # own excluded
    assert "failed" in failed.line and "4h-turning" in failed.line and "falls back" in failed.line
    # both predictions inside a wide interval: the measurement cannot tell them apart, never a verdict
    wide = verdict(
        "turning", "4h", pred, Measured(np.array([1.78, 1.84]), np.array([1.4, 1.5]), np.array([2.0, 2.1]))
    )
    assert wide.follows == "undecided" and wide.within and not wide.holds
    assert "could not decide" in wide.line and "falls back" in wide.line
    same = verdict(
        "turning", "4h", {"own_hours": 1.7, "total_hours": 1.7}, Measured(np.array([1.7]), nan[:1], nan[:1])
    )
    assert same.follows == "undecided" and not same.holds


def test_plan_check_switch_adds_the_curated_runs_before_plan_data(tmp_path):
    from e2e_scale.stages import pipeline
    from e2e_scale.stages.dag import study_steps
    from e2e_scale.study import compose

    args = [
        "profile=test",
        f"paths.root={tmp_path}",
        "pipeline.plan_data=true",
        "pipeline.plan_check=true",
        "fit_laws.seeds=[0,1]",
    ]
    cfg = compose(args, "pipeline")
    steps = pipeline.plan_check_steps(cfg, study_steps(cfg, args))
    labels = [s.label for s in steps]
    at = [s.stage for s in steps].index("plan-data")
    check = [s for s in steps if "(plan check)" in s.label and s.stage in ("train", "evaluate")]
    assert {s.cfg.dataset.name for s in check} == {f"{cfg.ladder.max_hours / 2:g}h-turning"}
    assert len(check) == 4 and all(labels.index(s.label) < at for s in check)  # 2 seeds x train, evaluate
    # the curated rung's own make-splits (its key names the rung) comes before its first train
    ladders = [i for i, s in enumerate(steps) if s.stage == "make-splits"]
    assert len(ladders) == 2 and ladders[1] < labels.index(check[0].label)
    assert steps[ladders[1]].artifact().key != steps[ladders[0]].artifact().key
    assert {int(s.cfg.train.seed) for s in check} == {0, 1}
    # the budget: the curated runs fit where the sized study leaves room for them
    sizing = {"predicted_s": {"train": 400.0, "evaluate": 80.0}, "after_s": 800.0}
    fits, extra = pipeline.plan_check_fits(cfg, sizing, 900.0, cfg.ladder.max_hours / 2)
    assert extra > 0 and fits == (800.0 + extra <= 900.0)
    assert not pipeline.plan_check_fits(cfg, sizing, 800.0, cfg.ladder.max_hours / 2)[0]
    # decided on the time the study took, where it has run: a study faster than predicted leaves room
    assert pipeline.plan_check_fits(cfg, sizing, 800.0, cfg.ladder.max_hours / 2, elapsed_s=800.0 - extra)[0]
    assert not pipeline.plan_check_fits(cfg, sizing, 900.0, cfg.ladder.max_hours / 2, elapsed_s=900.0)[0]
    # ... plus the predicted time of the steps still to run after it (a figure may cover several stages)
    sizing["predicted_s"]["closed-loop+report"] = 200.0
    spent = 800.0 - extra - 100.0
    assert pipeline.plan_check_fits(cfg, sizing, 800.0, cfg.ladder.max_hours / 2, spent)[0]
    assert not pipeline.plan_check_fits(cfg, sizing, 800.0, cfg.ladder.max_hours / 2, spent, ["report"])[0]
    assert compose(["profile=demo"], "pipeline").pipeline.plan_check


@pytest.mark.slow  # two plan-data runs (the figure each time)
def test_plan_data_reads_the_check_runs_and_falls_back_where_the_assumption_fails(tmp_path):
    from e2e_scale.stages import registry
    from e2e_scale.stages.plan_data import check_runs
    from e2e_scale.store import COMPLETE_MARKER, MANIFEST
    from e2e_scale.study import compose

    laws_csv, clusters_csv = tmp_path / "laws.csv", tmp_path / "clusters.csv"
    laws_table(LAWS, "team").to_csv(laws_csv, index=False)
    MIX.to_csv(clusters_csv, index=False)
    args = [
        "profile=test",
        f"paths.root={tmp_path / 'out'}",
        f"plan_data.laws_csv={laws_csv}",
        f"plan_data.clusters_csv={clusters_csv}",
        "plan_data.current_hours=20",
        "plan_data.targets.lane_change=null",
        "pipeline.plan_check=true",
        "plan_data.check.seeds=[0,1]",
    ]
    cfg = compose(args, "plan-data")
    runs = check_runs(cfg, args)
    name = runs[0].rung
    assert [r.rung for r in runs] == [name, name, name.split("-")[0], name.split("-")[0]]
    # the curated rung: 2 h holding 1 h of turns; the natural one 0.6 h; the pool 30 %. Turning is
    # M1 2 x^-0.5: own hours predict 2 (1 / 0.3)^-0.5 = 1.095 m on the curated rung, the total 2 * 2^-0.5
    info = {"hours": 2.0, "action_hours": 1.0, "natural_hours": 2.0, "natural_action_hours": 0.6}
    info |= {"pool_action_share": 0.3, "action_share": 0.5, "natural_action_share": 0.3}

    def finished(art, summary: dict, metrics: pd.DataFrame | None = None) -> None:
        """A finished artifact in the store's layout (manifest, COMPLETE), its upstream left unbuilt."""
        art.path.mkdir(parents=True, exist_ok=True)
        (art.path / MANIFEST).write_text(json.dumps({"stage": art.stage, "summary": summary}))
        if metrics is not None:
            metrics.to_csv(art.path / "metrics.csv", index=False)
        (art.path / COMPLETE_MARKER).write_text("now\n")

    finished(registry.artifact_for("make-splits", runs[0].cfg, runs[0].overrides), {"curated": {name: info}})

    def evaluations(curated: list[float], natural: list[float]) -> None:
        for r, v in zip(runs, [*curated, *natural], strict=True):
            row = {"split": "test", "metric": "fde", "scenario": "turning", "value": v, "n": 100}
            frame = pd.DataFrame([{**row, "lo": v - 0.05, "hi": v + 0.05}])
            finished(registry.artifact_for("evaluate", r.cfg, r.overrides), {}, frame)

    evaluations([1.40, 1.43], [1.42, 1.44])  # curated no better than natural: the total hours
    assert main(["plan-data", *args]) == 0
    (art,) = (tmp_path / "out" / "plan-data").glob("laws-*")
    md = (art / "plan.md").read_text()
    assert "The assumption failed" in md and "falls back to the natural mix" in md and name in md
    assert "curated_hours" not in pd.read_csv(art / "plan.csv")  # the natural mix alone
    check = pd.read_csv(art / "check.csv")
    assert list(check["kind"]) == ["curated"] * 2 + ["natural"] * 2
    assert check.loc[0, "own_hours"] == pytest.approx(2.0 * (1.0 / 0.3) ** -0.5)
    assert check.loc[0, "total_hours"] == pytest.approx(2.0 * 2.0**-0.5)
    evaluations([1.08, 1.12], [1.42, 1.44])  # curated as good as its turn hours say
    assert main(["plan-data", *args, "force=true"]) == 0
    (art,) = (tmp_path / "out" / "plan-data").glob("laws-*")
    md = (art / "plan.md").read_text()
    assert "The assumption held" in md and "-0.3%" not in md
    assert pd.read_csv(art / "plan.csv")["curated_hours"].notna().all()
    summary = registry.reader_of(registry.artifact_for("plan-data", cfg)).summary
    assert summary["assumption"] == "held" and not summary["fallback"]
    assert summary["check"]["ratio"]["measured"] == pytest.approx(1.10 / 1.43, abs=1e-3)
