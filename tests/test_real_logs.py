"""Log format contract v2 on data shaped like real logs: no cameras, no maps, unknown ODD, map crops, and
the defects real conversions make (lat/lon swapped, x/y in another frame, NaN heading, 5 Hz, oncoming
neighbours, successors that do not connect).

The folders are test_validate's small hand-built one, edited the way a real log differs from it.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from trajdata.maps.vec_map_elements import Polyline, RoadLane

from _log_fixtures import (
    ORIGIN,
    PARAMS,
    R_EARTH,
    _edit_ego,
    _edit_table,
    _lane,
    make_map,
    quarantined,
    run_checks,
    run_cli,
    validate_dir,
    write_log_folder,
)
from e2e_scale.geo import odd
from e2e_scale.geo.odd_classes import state_daylight
from e2e_scale.logs import checks, io, schema
from e2e_scale.logs.maps import read_vector_map


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log_folder(tmp_path_factory.mktemp("real") / "logs")


@pytest.fixture
def logs(template: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(template, tmp_path / "logs"))


def pose_only(logs: Path) -> None:
    """What a GNSS or pose log has: no frames, no cameras."""
    (logs / "frames.parquet").unlink()
    (logs / "cameras.parquet").unlink()
    shutil.rmtree(logs / "frames")


def map_less(logs: Path, surface: str = "unknown", road_type: str = "unknown") -> None:
    """No maps at all: null map ids, x/y on the tangent plane at each session's first state, a curved
    path (a phone trace), an anonymised start time and ODD the source does not know."""
    shutil.rmtree(logs / "maps")
    (logs / "maps.parquet").unlink()
    _edit_table(
        logs,
        "sessions.parquet",
        schema.SESSIONS,
        lambda df: df.assign(map_id=None, start_time_utc=pd.NaT, road_surface=surface),
    )

    def trace(df: pd.DataFrame) -> pd.DataFrame:
        out = []
        for k, (_sid, g) in enumerate(df.groupby("session_id", sort=False)):
            t = g["timestamp_s"].to_numpy()
            yaw = 0.3 * k + 0.02 * t  # a slow left curve
            step = 15.0 * 0.1
            x = np.concatenate([[0.0], np.cumsum(step * np.cos(yaw[:-1]))])
            y = np.concatenate([[0.0], np.cumsum(step * np.sin(yaw[:-1]))])
            lat0, lon0 = 52.5 + 0.01 * k, 13.4
            lat = lat0 + np.degrees(y / R_EARTH)
            lon = lon0 + np.degrees(x / (R_EARTH * math.cos(math.radians(lat0))))
            out.append(g.assign(x=x, y=y, lat=lat, lon=lon, heading=yaw, map_id=None, road_type=road_type))
        return pd.concat(out)

    _edit_ego(logs, trace)


# ----------------------------------------------------------------------------- §1: the contract


def test_pose_only_log_is_valid_and_reported_as_information(logs: Path) -> None:
    pose_only(logs)
    report = run_checks(logs)
    assert report.defects == [] and report.usable and report.pose_only
    assert [n.check for n in report.notes] == ["pose_only"]
    assert not quarantined(report)


@pytest.mark.parametrize("keep", ["frames.parquet", "cameras.parquet", "frames"])
def test_camera_tables_are_all_or_nothing(logs: Path, keep: str) -> None:
    for name in schema.CAMERA_GROUP:
        if name != keep:
            shutil.rmtree(logs / name) if name == "frames" else (logs / name).unlink()
    report = run_checks(logs)
    assert [d.check for d in report.structural] == ["incomplete_cameras"] and not report.usable


def test_map_less_gnss_session_with_unknown_odd_is_valid(logs: Path) -> None:
    pose_only(logs)
    map_less(logs)
    report = run_checks(logs)
    assert report.defects == [], report.counts_by_check()
    assert {n.check for n in report.notes} == {"pose_only", "no_maps"} and report.usable
    assert report.sessions["state_rate_hz"].tolist() == pytest.approx([10.0] * 3)


def test_map_less_folder_that_names_a_map_is_a_defect(logs: Path) -> None:
    map_less(logs)
    _edit_table(
        logs,
        "sessions.parquet",
        schema.SESSIONS,
        lambda df: df.assign(map_id=df["map_id"].mask(df["session_id"] == "s1", "test:m0")),
    )
    report = run_checks(logs)
    assert report.counts_by_check() == {"unknown_map": 1} and quarantined(report) == {"s1"}


def test_unknown_start_time_gives_unknown_daylight_never_an_invented_class() -> None:
    sessions = pd.DataFrame(
        {
            "session_id": ["day", "anon"],
            "start_time_utc": [pd.Timestamp("2024-06-01 10:00", tz="UTC"), pd.NaT],
        }
    )
    ego = pd.DataFrame({"session_id": ["day", "anon", "anon"], "timestamp_s": [0.0, 0.0, 1.0], "lat": 48.1})
    ego["lon"] = 11.5
    assert list(state_daylight(sessions, ego)) == ["day", "unknown", "unknown"]


def test_unknown_classes_are_left_out_of_balancing_and_reported_as_a_share() -> None:
    sessions = pd.DataFrame(
        {
            "session_id": ["a", "b"],
            "start_time_utc": [pd.Timestamp("2024-06-01 10:00", tz="UTC"), pd.NaT],
            "road_surface": ["dry", "unknown"],
        }
    )
    n = 11
    ego = pd.DataFrame(
        {
            "session_id": ["a"] * n + ["b"] * n,
            "timestamp_s": np.tile(np.arange(n) * 0.1, 2),
            "lat": 48.1,
            "lon": 11.5,
            "road_type": ["urban"] * n + ["unknown"] * n,
            "speed_mps": 10.0,
        }
    )
    codes = odd.state_category_codes(sessions, ego)
    sess = np.repeat([0, 1], n)
    w = odd.state_weights(sess, ego["timestamp_s"].to_numpy())
    hours = odd.odd_hours(sess, 2, codes, w)
    session_hours = np.bincount(sess, weights=w) / 3600
    unknown = odd.unknown_shares(session_hours, hours)
    dims = list(odd.LAYOUT.dims)
    # a: everything known; b: road type, daylight and surface unknown, speed known
    assert unknown[0].tolist() == pytest.approx([0, 0, 0, 0])
    assert unknown[1, [dims.index(d) for d in ("road_type", "daylight", "surface")]] == pytest.approx(
        [1, 1, 1]
    )
    assert unknown[1, dims.index("speed")] == pytest.approx(0)
    both = odd.unknown_shares(session_hours.sum()[None], hours.sum(axis=0)[None])[0]
    assert both[dims.index("surface")] == pytest.approx(0.5)
    # the known mix of the pool is a's alone: 100 % urban, 100 % dry
    shares = odd.shares_frame(hours.sum(axis=0)[None], ["pool"]).iloc[0]
    assert shares["road_type:urban"] == pytest.approx(1.0) and shares["surface:dry"] == pytest.approx(1.0)


def crop(logs: Path) -> None:
    """A map crop: the lanes at its edges name lanes outside it."""
    lanes = [
        _lane("r0", 0, 300, 0.0, next_lanes={"r1"}, prev_lanes={"outside-west"}, adj_lanes_left={"l0"}),
        _lane("r1", 300, 600, 0.0, prev_lanes={"r0"}, next_lanes={"outside-east"}, adj_lanes_left={"l1"}),
        _lane("l0", 0, 300, 3.5, next_lanes={"l1"}, adj_lanes_right={"r0"}),
        _lane("l1", 300, 600, 3.5, prev_lanes={"l0"}, adj_lanes_right={"r1"}, adj_lanes_left={"gone"}),
    ]
    io.save_vector_map(make_map("test:m0", lanes), io.map_file(logs, "test:m0"))


def test_map_crop_references_are_dropped_where_the_map_is_read_and_counted(logs: Path) -> None:
    crop(logs)
    read = read_vector_map(io.map_file(logs, "test:m0"))
    assert read.dropped_count == 3
    lanes = {lane.id: lane for lane in read.lanes}
    assert lanes["r0"].prev_lanes == set() and lanes["r1"].next_lanes == set()
    assert lanes["l1"].adj_lanes_left == set() and lanes["r0"].next_lanes == {"r1"}
    report = run_checks(logs)
    assert report.defects == [] and not quarantined(report)
    assert report.dropped_lane_refs == {"test:m0": 3}
    assert [n.check for n in report.notes] == ["dropped_lane_refs"] and "3 reference(s)" in report.notes[
        0
    ].message


def test_pose_only_map_crop_log_through_the_cli(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """validate passes it, the manifest counts the dropped references; train, evaluate and closed-loop
    refuse it in one line naming the missing cameras."""
    pose_only(logs)
    crop(logs)
    root = tmp_path / "out"
    assert run_cli(monkeypatch, logs, root) == 0
    art = validate_dir(root)
    manifest = json.loads((art / "manifest.json").read_text())
    assert manifest["summary"]["pose_only"] is True and manifest["summary"]["usable"] is True
    assert manifest["summary"]["dropped_lane_refs"] == 3 and manifest["counts"]["dropped_lane_refs"] == 3
    assert set(pd.read_parquet(art / "notes.parquet")["check"]) == {"pose_only", "dropped_lane_refs"}
    assert "pose_only" in (art / "report.md").read_text()
    capfd.readouterr()
    from e2e_scale import cli

    for stage in ("train", "evaluate", "closed-loop"):
        assert cli.main([stage, f"paths.root={root}", f"source={logs}", "cameras=three", "dataset=1h"]) == 1
        err = capfd.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "pose-only" in err[0] and "front, left, right" in err[0], err
        assert err[0].startswith(f"e2e-scale {stage}: error: {stage}:")


# ------------------------------------------------------------------ §3: what real logs get wrong


def swapped_latlon(logs: Path) -> None:
    _edit_ego(
        logs,
        lambda df: df.assign(
            lat=df["lon"].where(df["session_id"] == "s1", df["lat"]),
            lon=df["lat"].where(df["session_id"] == "s1", df["lon"]),
        ),
    )


def xy_in_another_frame(logs: Path) -> None:
    """x/y from another origin (1 km west of the map's): what a per-session local frame gives."""
    _edit_ego(logs, lambda df: df.assign(x=df["x"].mask(df["session_id"] == "s2", df["x"] + 1000.0)))


def nan_heading(logs: Path) -> None:
    at = lambda df: (df["session_id"] == "s0") & (df["state_index"].between(20, 29))  # noqa: E731
    _edit_ego(logs, lambda df: df.assign(heading=df["heading"].mask(at(df))))


def nan_jerk(logs: Path) -> None:
    _edit_ego(logs, lambda df: df.assign(jerk_mps3=df["jerk_mps3"].mask(df["session_id"] == "s2", np.inf)))


def five_hz(logs: Path) -> None:
    _edit_ego(
        logs,
        lambda df: df.assign(
            timestamp_s=df["timestamp_s"].mask(df["session_id"] == "s1", df["timestamp_s"] * 2)
        ),
    )


def _reversed(lane: RoadLane) -> RoadLane:
    flip = lambda pl: Polyline(pl.points[::-1].copy())  # noqa: E731
    return RoadLane(
        lane.id,
        flip(lane.center),
        flip(lane.right_edge),
        flip(lane.left_edge),
        adj_lanes_left=lane.adj_lanes_left,
        adj_lanes_right=lane.adj_lanes_right,
    )


def oncoming_neighbour(logs: Path) -> None:
    """A two-way road whose oncoming lane is given as the left neighbour (the format forbids it)."""
    lanes = [
        _lane("r0", 0, 600, 0.0, adj_lanes_left={"o0"}),
        _reversed(_lane("o0", 0, 600, 3.5)),
    ]
    io.save_vector_map(make_map("test:m1", lanes), io.map_file(logs, "test:m1"))


def disconnected_successor(logs: Path) -> None:
    lanes = [
        _lane("r0", 0, 300, 0.0, next_lanes={"r1"}),
        _lane("r1", 320, 600, 0.0, prev_lanes={"r0"}),  # starts 20 m after r0 ends
    ]
    io.save_vector_map(make_map("test:m1", lanes), io.map_file(logs, "test:m1"))


REAL_DEFECTS: list[tuple[Callable[[Path], None], str, set[str], str]] = [
    (swapped_latlon, "latlon_xy_mismatch", {"s1"}, "ego_states.parquet"),
    (xy_in_another_frame, "latlon_xy_mismatch", {"s2"}, "ego_states.parquet"),
    (nan_heading, "nan_heading", {"s0"}, "ego_states.parquet"),
    (nan_jerk, "nan_jerk", {"s2"}, "ego_states.parquet"),
    (five_hz, "off_nominal_rate", {"s1"}, "ego_states.parquet"),
    (oncoming_neighbour, "oncoming_neighbour", {"s2"}, "maps/test__m1.pb"),
    (disconnected_successor, "disconnected_successor", {"s2"}, "maps/test__m1.pb"),
]


@pytest.mark.parametrize(
    ("corrupt", "check", "sessions", "file"), REAL_DEFECTS, ids=[c[0].__name__ for c in REAL_DEFECTS]
)
def test_real_log_defect_is_caught_with_file_and_row(
    logs: Path, corrupt: Callable[[Path], None], check: str, sessions: set[str], file: str
) -> None:
    corrupt(logs)
    report = run_checks(logs)
    found = [d for d in report.defects if d.check == check]
    assert len(found) == 1, report.counts_by_check()  # one record per session (or lane), not per state
    (d,) = found
    assert d.file == file and d.row is not None
    assert quarantined(report) == sessions and report.usable
    if file == "ego_states.parquet":
        ego = pd.read_parquet(logs / file)
        assert ego["session_id"].iat[d.row] == next(iter(sessions))


def test_defect_rows_point_at_the_first_bad_state(logs: Path) -> None:
    nan_heading(logs)
    five_hz(logs)
    by_check = {d.check: d for d in run_checks(logs).defects}
    assert by_check["nan_heading"].row == 20 and "10 state(s)" in by_check["nan_heading"].message
    assert by_check["off_nominal_rate"].row == 300 and "5 Hz" in by_check["off_nominal_rate"].message
    assert by_check["nan_heading"].session_id == "s0"


def test_rate_of_every_session_is_reported(logs: Path) -> None:
    five_hz(logs)
    rates = run_checks(logs).sessions.set_index("session_id")["state_rate_hz"]
    assert rates.to_dict() == pytest.approx({"s0": 10.0, "s1": 5.0, "s2": 10.0})


def test_oncoming_neighbour_names_both_lanes_and_the_angle(logs: Path) -> None:
    oncoming_neighbour(logs)
    (d,) = [d for d in run_checks(logs).defects if d.check == "oncoming_neighbour"]
    assert "'r0'" in d.message and "'o0'" in d.message and "180 deg" in d.message and d.row == 0


def test_a_metric_map_frame_turned_like_utm_passes_but_a_swap_of_x_and_y_does_not() -> None:
    from _log_fixtures import ego_for

    ego = ego_for("a", "m:a", 0.0)
    x, y = ego["x"].to_numpy(), ego["y"].to_numpy()
    turn = math.radians(2.0)  # a UTM grid's convergence a zone's width from its meridian
    turned = ego.assign(x=0.9996 * (x * math.cos(turn) - y * math.sin(turn)), y=x * math.sin(turn))
    origins = {"m:a": ORIGIN}
    assert checks.check_ego_states(turned, ["a"], {"m:a"}, **PARAMS, origins=origins) == []
    swapped = ego.assign(x=y + 50.0, y=x)
    found = checks.check_ego_states(swapped, ["a"], {"m:a"}, **PARAMS, origins=origins)
    assert [d.check for d in found] == ["latlon_xy_mismatch"]


def test_split_and_ladder_of_a_map_less_pose_only_log_report_the_unknown_share(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A GNSS-only folder goes through validate, split and make-splits; the unknown shares are reported."""
    from e2e_scale import cli

    pose_only(logs)
    map_less(logs)
    known = {"s0"}  # one session with its ODD known: dry, urban, a start time

    def some_known(df: pd.DataFrame) -> pd.DataFrame:
        return df.assign(road_type=df["road_type"].mask(df["session_id"].isin(known), "urban"))

    _edit_ego(logs, some_known)
    _edit_table(
        logs,
        "sessions.parquet",
        schema.SESSIONS,
        lambda df: df.assign(
            road_surface=df["road_surface"].mask(df["session_id"].isin(known), "dry"),
            start_time_utc=df["start_time_utc"].mask(
                df["session_id"].isin(known), pd.Timestamp("2024-06-01 10:00", tz="UTC")
            ),
        ),
    )
    root = tmp_path / "out"
    args = ["profile=test", f"paths.root={root}", f"source={logs}"]
    assert run_cli(monkeypatch, logs, root, "profile=test") == 0
    # a handful of short sessions: the test ratios' val and test get no cluster (a degenerate split)
    assert cli.main(["split", *args, "split.allow_degenerate=true"]) == 0
    (split_dir,) = (root / "split").glob("test-*")
    summary = json.loads((split_dir / "manifest.json").read_text())["summary"]
    sessions = pd.read_parquet(split_dir / "sessions.parquet").set_index("session_id")
    for name, v in summary["splits"].items():
        ids = set(sessions.index[sessions["split"] == name])
        expected = 0.0 if ids <= known else (1.0 if not ids & known else None)
        if expected is not None:
            assert v["unknown_share"]["surface"] == pytest.approx(expected), (name, ids)
            assert v["unknown_share"]["daylight"] == pytest.approx(expected)
        assert v["unknown_share"]["speed"] == 0.0
    assert "unknown surface" in (split_dir / "report.md").read_text()
    rung = ["ladder.granularity=segment", "ladder.min_hours=0.0078125", "ladder.max_hours=0.0078125"]
    assert cli.main(["make-splits", *args, *rung]) == 0
    (ladder_dir,) = (root / "make-splits").glob("test-*")
    lad = json.loads((ladder_dir / "manifest.json").read_text())["summary"]
    (share,) = lad["unknown_share"].values()
    seg = pd.read_parquet(next((ladder_dir / "rungs").glob("*.parquet")))
    unknown_hours = seg.loc[~seg["session_id"].isin(known), "hours"].sum()
    assert share["surface"] == pytest.approx(unknown_hours / seg["hours"].sum(), abs=1e-3)


def _arc(lane_id: str, radius: float, reverse: bool = False, **refs: set[str]) -> RoadLane:
    """A half circle (a hairpin) of ``radius`` around the origin, counter-clockwise unless ``reverse``."""
    a = np.linspace(0.0, math.pi, max(3, int(math.pi * radius)))[:: -1 if reverse else 1]
    pts = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros_like(a), np.zeros_like(a)], axis=1)
    return RoadLane(lane_id, Polyline(pts), **refs)


def test_lane_graph_checks_compare_directions_where_curved_lanes_are_closest() -> None:
    """On a hairpin the two lanes' chords point the same way whatever their directions: the check must
    compare them where they run side by side."""
    same = [_arc("in", 20.0, adj_lanes_right={"out"}), _arc("out", 23.5, adj_lanes_left={"in"})]
    assert checks.check_lane_geometry("m:x", same, "maps/m__x.pb", 2.0, 90.0) == []
    against = [_arc("in", 20.0, adj_lanes_right={"out"}), _arc("out", 23.5, reverse=True)]
    (d,) = checks.check_lane_geometry("m:x", against, "maps/m__x.pb", 2.0, 90.0)
    assert d.check == "oncoming_neighbour" and d.row == 0 and d.map_id == "m:x"
    chain = [_arc("a", 20.0, next_lanes={"b"}), _arc("b", 20.0, reverse=True)]  # b starts where a ends
    assert checks.check_lane_geometry("m:x", chain, "maps/m__x.pb", 2.0, 90.0) == []
    chain[1] = _arc("b", 20.0)  # b starts at a's start, 40 m from a's end
    (d,) = checks.check_lane_geometry("m:x", chain, "maps/m__x.pb", 2.0, 90.0)
    assert d.check == "disconnected_successor" and "40.0 m" in d.message
