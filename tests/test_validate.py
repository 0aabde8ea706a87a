"""`e2e-scale validate`: a hand-built valid log folder passes; each defect quarantines the right session.

The folder is built here (not by the world generator) so these tests pin the contract, not one producer.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import Polyline, RoadLane

from e2e_scale import cli
from e2e_scale.logs import checks, io, schema

R_EARTH = 6_371_008.8
ORIGIN = (48.1, 11.5)
RATE_HZ = 10.0
STATES = 300
SPEED = 15.0
FRAME_STRIDE = 50
CAM_W, CAM_H = 32, 16
#: session -> (map, start x in the map frame [m])
SESSIONS = {"s0": ("test:m0", 0.0), "s1": ("test:m0", 100.0), "s2": ("test:m1", 20.0)}
PARAMS = {"max_speed_mps": 90.0, "max_jump_slack_m": 5.0}
Edit = Callable[[pd.DataFrame], pd.DataFrame]


# ----------------------------------------------------------------------------------------------- fixture


def _lane(lane_id: str, x0: float, x1: float, y: float, **refs: set[str]) -> RoadLane:
    xs = np.arange(x0, x1 + 0.5, 1.0)
    center = np.stack([xs, np.full_like(xs, y), np.zeros_like(xs), np.zeros_like(xs)], axis=1)
    left = np.stack([xs, np.full_like(xs, y + 1.75), np.zeros_like(xs)], axis=1)
    right = np.stack([xs, np.full_like(xs, y - 1.75), np.zeros_like(xs)], axis=1)
    return RoadLane(lane_id, Polyline(center), Polyline(left), Polyline(right), **refs)


def make_map(map_id: str, lanes: list[RoadLane] | None = None) -> VectorMap:
    """A two-lane straight road in two pieces: r0 -> r1 on the right, l0 -> l1 on its left."""
    if lanes is None:
        lanes = [
            _lane("r0", 0, 300, 0.0, next_lanes={"r1"}, adj_lanes_left={"l0"}),
            _lane("r1", 300, 600, 0.0, prev_lanes={"r0"}, adj_lanes_left={"l1"}),
            _lane("l0", 0, 300, 3.5, next_lanes={"l1"}, adj_lanes_right={"r0"}),
            _lane("l1", 300, 600, 3.5, prev_lanes={"l0"}, adj_lanes_right={"r1"}),
        ]
    vec_map = VectorMap(map_id=map_id, extent=np.array([0.0, -5.0, 0.0, 600.0, 10.0, 0.0]))
    for lane in lanes:
        vec_map.add_map_element(lane)
    return vec_map


def _latlon(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat0, lon0 = ORIGIN
    lat = lat0 + np.degrees(y / R_EARTH)
    lon = lon0 + np.degrees(x / (R_EARTH * math.cos(math.radians(lat0))))
    return lat, lon


def ego_for(session_id: str, map_id: str, x0: float) -> pd.DataFrame:
    t = np.arange(STATES) / RATE_HZ
    x = x0 + SPEED * t
    y = np.zeros(STATES)
    lat, lon = _latlon(x, y)
    return pd.DataFrame(
        {
            "session_id": session_id,
            "state_index": np.arange(STATES, dtype=np.int32),
            "timestamp_s": t,
            "lat": lat,
            "lon": lon,
            "x": x,
            "y": y,
            "heading": 0.0,
            "speed_mps": SPEED,
            "accel_mps2": 0.0,
            "jerk_mps3": 0.0,
            "road_type": "urban",
            "map_id": map_id,
        }
    )


def write_log_folder(root: Path) -> Path:
    """A small folder that meets docs/data-format.md: 3 sessions on 2 maps, 10 Hz states, JPEG frames."""
    root.mkdir(parents=True, exist_ok=True)
    sessions = pd.DataFrame(
        {
            "session_id": list(SESSIONS),
            "region": "testville",
            "country": "DE",
            "map_id": [m for m, _ in SESSIONS.values()],
            "start_time_utc": pd.Timestamp("2024-06-01 10:00", tz="UTC"),
            "duration_s": (STATES - 1) / RATE_HZ,
            "distance_m": SPEED * (STATES - 1) / RATE_HZ,
            "road_surface": ["dry", "wet", "snow"],
        }
    )
    io.write_table(sessions, root / "sessions.parquet", schema.SESSIONS)
    ego = pd.concat([ego_for(s, m, x0) for s, (m, x0) in SESSIONS.items()], ignore_index=True)
    io.write_table(ego, root / "ego_states.parquet", schema.EGO_STATES)
    rng = np.random.default_rng(0)
    frames = []
    for s in SESSIONS:
        for cam in schema.CAMERAS:
            for k in range(0, STATES, FRAME_STRIDE):
                rel = io.frame_path(s, cam, k)
                ok, buf = cv2.imencode(".jpg", rng.integers(0, 255, (CAM_H, CAM_W, 3), dtype=np.uint8))
                assert ok
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                (root / rel).write_bytes(buf.tobytes())
                frames.append({"session_id": s, "state_index": k, "camera": cam, "path": rel})
    io.write_table(pd.DataFrame(frames), root / "frames.parquet", schema.FRAMES)
    cameras = pd.DataFrame(
        {
            "camera": list(schema.CAMERAS),
            "width": CAM_W,
            "height": CAM_H,
            "fx": 13.4,
            "fy": 13.4,
            "cx": CAM_W / 2,
            "cy": CAM_H / 2,
            "x_m": 1.0,
            "y_m": 0.0,
            "z_m": 1.5,
            "yaw_rad": [0.0, 1.22, -1.22],
            "pitch_rad": 0.0,
            "roll_rad": 0.0,
        }
    )
    io.write_table(cameras, root / "cameras.parquet", schema.CAMERAS_TABLE)
    map_ids = sorted({m for m, _ in SESSIONS.values()})
    maps = pd.DataFrame(
        {
            "map_id": map_ids,
            "region": "testville",
            "country": "DE",
            "origin_lat": ORIGIN[0],
            "origin_lon": ORIGIN[1],
        }
    )
    io.write_table(maps, root / "maps.parquet", schema.MAPS)
    for m in map_ids:
        io.save_vector_map(make_map(m), io.map_file(root, m))
    return root


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log_folder(tmp_path_factory.mktemp("template") / "logs")


@pytest.fixture
def logs(template: Path, tmp_path: Path) -> Path:
    """A fresh copy of the valid folder, to corrupt."""
    return Path(shutil.copytree(template, tmp_path / "logs"))


def run_cli(monkeypatch: pytest.MonkeyPatch, source: Path | str | None, root: Path, *extra: str) -> int:
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    args = ["validate", f"paths.root={root}", *extra]
    if source is not None:
        args.append(f"source={source}")
    return cli.main(args)


def validate_dir(root: Path) -> Path:
    (art,) = [p for p in (root / "validate").iterdir() if not p.name.startswith(".")]
    return art


def run_checks(logs: Path, **kw: object) -> checks.FolderReport:
    return checks.check_folder(logs, **{**PARAMS, **kw})


def quarantined(report: checks.FolderReport) -> set[str]:
    return set(report.sessions.loc[report.sessions["status"] == "quarantined", "session_id"])


# ------------------------------------------------------------------------------------------ corruptions


def _edit_table(logs: Path, name: str, table_schema: pa.Schema, fn: Edit) -> None:
    df = pd.read_parquet(logs / name)
    io.write_table(fn(df), logs / name, table_schema)


def _edit_ego(logs: Path, fn: Edit) -> None:
    _edit_table(logs, "ego_states.parquet", schema.EGO_STATES, fn)


def _at(df: pd.DataFrame, session: str, index: int) -> pd.Series:
    return (df["session_id"] == session) & (df["state_index"] == index)


def nan_timestamp(logs: Path) -> None:
    _edit_ego(logs, lambda df: df.assign(timestamp_s=df["timestamp_s"].mask(_at(df, "s1", 100))))


def non_monotonic_timestamp(logs: Path) -> None:
    _edit_ego(logs, lambda df: df.assign(timestamp_s=df["timestamp_s"].mask(_at(df, "s1", 100), 9.85)))


def lat_out_of_range(logs: Path) -> None:
    _edit_ego(logs, lambda df: df.assign(lat=df["lat"].mask(_at(df, "s2", 10), 123.0)))


def teleport_xy(logs: Path) -> None:
    late = lambda df: (df["session_id"] == "s0") & (df["state_index"] >= 150)  # noqa: E731
    _edit_ego(logs, lambda df: df.assign(x=df["x"].mask(late(df), df["x"] + 500.0)))


def teleport_latlon(logs: Path) -> None:
    late = lambda df: (df["session_id"] == "s2") & (df["state_index"] >= 200)  # noqa: E731
    _edit_ego(logs, lambda df: df.assign(lat=df["lat"].mask(late(df), df["lat"] + 0.01)))


def missing_frame(logs: Path) -> None:
    (logs / io.frame_path("s1", "left", 100)).unlink()


def undecodable_frame(logs: Path) -> None:
    (logs / io.frame_path("s2", "front", 50)).write_bytes(b"this is not a jpeg" * 10)


def empty_session(logs: Path) -> None:
    _edit_ego(logs, lambda df: df[df["session_id"] != "s1"])
    _edit_table(logs, "frames.parquet", schema.FRAMES, lambda df: df[df["session_id"] != "s1"])


def unknown_road_type(logs: Path) -> None:
    _edit_ego(logs, lambda df: df.assign(road_type=df["road_type"].mask(_at(df, "s0", 42), "highway")))


def unknown_road_surface(logs: Path) -> None:
    _edit_table(
        logs,
        "sessions.parquet",
        schema.SESSIONS,
        lambda df: df.assign(road_surface=df["road_surface"].mask(df["session_id"] == "s2", "icy")),
    )


def dangling_lane_ref(logs: Path) -> None:
    lanes = [
        _lane("r0", 0, 300, 0.0, next_lanes={"r1", "ghost"}),
        _lane("r1", 300, 600, 0.0, prev_lanes={"r0"}),
    ]
    io.save_vector_map(make_map("test:m1", lanes), io.map_file(logs, "test:m1"))


def no_lanes(logs: Path) -> None:
    io.save_vector_map(make_map("test:m0", []), io.map_file(logs, "test:m0"))


def unreadable_map(logs: Path) -> None:
    io.map_file(logs, "test:m1").write_bytes(b"\xff" * 64)


def missing_map_file(logs: Path) -> None:
    io.map_file(logs, "test:m1").unlink()


def session_unknown_map(logs: Path) -> None:
    _edit_table(
        logs,
        "sessions.parquet",
        schema.SESSIONS,
        lambda df: df.assign(map_id=df["map_id"].mask(df["session_id"] == "s2", "test:nowhere")),
    )


def frame_unknown_state(logs: Path) -> None:
    _edit_table(
        logs,
        "frames.parquet",
        schema.FRAMES,
        lambda df: df.assign(state_index=df["state_index"].mask(df.index == 0, 9999)),
    )


CORRUPTIONS = [
    (nan_timestamp, "nan_timestamp", {"s1"}),
    (non_monotonic_timestamp, "non_monotonic_timestamp", {"s1"}),
    (lat_out_of_range, "lat_out_of_range", {"s2"}),
    (teleport_xy, "jump_xy", {"s0"}),
    (teleport_latlon, "jump_latlon", {"s2"}),
    (missing_frame, "missing_frame", {"s1"}),
    (undecodable_frame, "undecodable_frame", {"s2"}),
    (empty_session, "empty_session", {"s1"}),
    (unknown_road_type, "unknown_road_type", {"s0"}),
    (unknown_road_surface, "unknown_road_surface", {"s2"}),
    (no_lanes, "no_lanes", {"s0", "s1"}),
    (unreadable_map, "unreadable_map", {"s2"}),
    (missing_map_file, "missing_map_file", {"s2"}),
    (session_unknown_map, "unknown_map", {"s2"}),
    (frame_unknown_state, "unknown_state_index", {"s0"}),
]


# ---------------------------------------------------------------------------------------------- tests


def test_valid_folder_has_no_defects(template: Path) -> None:
    report = run_checks(template)
    assert report.defects == []
    assert report.usable and report.usable_sessions == len(SESSIONS)


@pytest.mark.parametrize(("corrupt", "check", "sessions"), CORRUPTIONS, ids=[c[1] for c in CORRUPTIONS])
def test_defect_is_caught_and_right_session_quarantined(
    logs: Path, corrupt: Callable[[Path], None], check: str, sessions: set[str]
) -> None:
    corrupt(logs)
    report = run_checks(logs)
    assert check in report.counts_by_check(), report.counts_by_check()
    assert quarantined(report) == sessions
    assert report.usable  # the other sessions survive
    found = [d for d in report.defects if d.check == check]
    assert all(d.file for d in found)
    status = report.sessions.set_index("session_id")
    for s in sessions:
        assert check in status.at[s, "reason"] or "map '" in status.at[s, "reason"]


def test_defect_rows_point_at_the_file_row(logs: Path) -> None:
    nan_timestamp(logs)
    lat_out_of_range(logs)
    report = run_checks(logs)
    ego = pd.read_parquet(logs / "ego_states.parquet")
    by_check = {d.check: d for d in report.defects}
    d = by_check["nan_timestamp"]
    assert d.file == "ego_states.parquet" and d.session_id == "s1" and d.map_id == "test:m0"
    assert math.isnan(ego["timestamp_s"].iat[d.row])
    d = by_check["lat_out_of_range"]
    assert ego["lat"].iat[d.row] == 123.0 and d.session_id == "s2"
    assert (by_check["nan_timestamp"].row, d.row) == (STATES + 100, 2 * STATES + 10)


def test_teleport_is_one_defect_at_the_jump(logs: Path) -> None:
    teleport_xy(logs)
    jumps = [d for d in run_checks(logs).defects if d.check == "jump_xy"]
    assert [d.row for d in jumps] == [150]  # s0 starts at row 0; the states after the jump move normally


def test_decode_frames_false_only_checks_existence(logs: Path) -> None:
    undecodable_frame(logs)
    missing_frame(logs)
    counts = run_checks(logs, decode_frames=False).counts_by_check()
    assert counts == {"missing_frame": 1}


def test_frame_size_must_match_camera(logs: Path) -> None:
    _, buf = cv2.imencode(".jpg", np.zeros((CAM_H * 2, CAM_W, 3), np.uint8))
    (logs / io.frame_path("s0", "right", 0)).write_bytes(buf.tobytes())
    report = run_checks(logs)
    assert report.counts_by_check() == {"frame_size_mismatch": 1} and quarantined(report) == {"s0"}


@pytest.mark.parametrize(
    ("table", "drop", "check"),
    [
        ("frames.parquet", None, "incomplete_cameras"),  # cameras.parquet and frames/ are there
        ("ego_states.parquet", None, "missing_table"),
        ("ego_states.parquet", "lat", "missing_column"),
        ("sessions.parquet", "road_surface", "missing_column"),
    ],
)
def test_structural_defects_make_the_folder_unusable(
    logs: Path, table: str, drop: str | None, check: str
) -> None:
    if drop is None:
        (logs / table).unlink()
    else:
        df = pd.read_parquet(logs / table).drop(columns=[drop])
        df.to_parquet(logs / table, index=False)
    report = run_checks(logs)
    assert report.structural and not report.usable
    assert {d.check for d in report.structural} == {check}
    assert all(d.file == table for d in report.structural)
    # a folder that is not usable never reports a usable session
    assert report.usable_sessions == 0 and set(report.sessions["status"]) == {"quarantined"}
    assert report.sessions["reason"].str.startswith("folder not usable").all()


def test_ego_states_as_a_folder_of_parts(logs: Path) -> None:
    ego = pd.read_parquet(logs / "ego_states.parquet")
    (logs / "ego_states.parquet").unlink()
    ego.loc[ego.index[STATES + 7], "lat"] = -91.0  # s1, row 7 of the second part
    for k, s in enumerate(SESSIONS):
        io.write_table(
            ego[ego["session_id"] == s], logs / "ego_states.parquet" / f"part-{k}.parquet", schema.EGO_STATES
        )
    report = run_checks(logs)
    (d,) = report.defects
    assert (d.check, d.file, d.row, d.session_id) == (
        "lat_out_of_range",
        "ego_states.parquet/part-1.parquet",
        7,
        "s1",
    )


def test_ego_checks_are_order_independent_and_nan_cannot_hide_a_step_back() -> None:
    ego = ego_for("a", "m:a", 0.0)
    shuffled = ego.sample(frac=1.0, random_state=1)
    assert checks.check_ego_states(shuffled, ["a"], {"m:a"}, **PARAMS) == []
    ts = ego["timestamp_s"].to_numpy().copy()
    ts[10] = np.nan
    ts[11] = ts[9] - 0.05  # behind the last finite timestamp, ahead of nothing (the NaN)
    found = checks.check_ego_states(ego.assign(timestamp_s=ts), ["a"], {"m:a"}, **PARAMS)
    assert [(d.check, d.row) for d in found] == [("nan_timestamp", 10), ("non_monotonic_timestamp", 11)]


def test_jump_threshold_scales_with_dt() -> None:
    ego = ego_for("a", "m:a", 0.0).iloc[:3].copy()
    ego["x"] = [0.0, 0.0, 0.0]
    ego["lat"], ego["lon"] = _latlon(ego["x"].to_numpy(), ego["y"].to_numpy())
    limit = PARAMS["max_speed_mps"] * 0.1 + PARAMS["max_jump_slack_m"]
    ego["x"] = [0.0, limit - 0.1, 2 * limit + 0.1]  # first step allowed, second one just too far
    found = checks.check_ego_states(ego, ["a"], {"m:a"}, **PARAMS)
    assert [(d.check, d.row) for d in found] == [("jump_xy", 2)]


def test_ego_checks_report_duplicate_state_and_unknown_session() -> None:
    ego = pd.concat([ego_for("a", "m:a", 0.0), ego_for("zz", "m:a", 0.0)], ignore_index=True)
    ego.loc[5, "state_index"] = 4
    found = checks.check_ego_states(ego, ["a", "b"], {"m:a"}, **PARAMS)
    got = {(d.check, d.session_id) for d in found}
    assert (
        ("bad_state_index", "a") in got and ("unknown_session", "zz") in got and ("empty_session", "b") in got
    )


def test_orphan_states_are_reported_once_and_not_checked_row_by_row() -> None:
    orphan = ego_for("zz", "m:a", 0.0).assign(timestamp_s=np.nan)
    ego = pd.concat([ego_for("a", "m:a", 0.0), orphan], ignore_index=True)
    ego.loc[len(ego) - 1, "session_id"] = None
    found = checks.check_ego_states(ego, ["a"], {"m:a"}, **PARAMS)
    assert sorted((d.row, d.check, d.session_id) for d in found) == [
        (STATES, "unknown_session", "zz"),
        (2 * STATES - 1, "unknown_session", None),
    ]


def test_wrong_column_type_is_structural(logs: Path) -> None:
    ego = pd.read_parquet(logs / "ego_states.parquet")
    ego.assign(timestamp_s=ego["timestamp_s"].astype(str)).to_parquet(
        logs / "ego_states.parquet", index=False
    )
    report = run_checks(logs)
    assert [(d.check, d.file) for d in report.structural] == [("wrong_column_type", "ego_states.parquet")]
    assert not report.usable


def test_check_lanes_on_plain_records() -> None:
    from e2e_scale.logs.maps import DroppedRef, dangling_refs

    lanes = [
        checks.LaneRefs("a", next_lanes=frozenset({"b"})),
        checks.LaneRefs("b", adj_lanes_left=frozenset({"x"})),
    ]
    assert checks.check_lanes("m:x", lanes, "maps/m__x.pb") == []  # no geometry: only the count
    assert dangling_refs(lanes) == [DroppedRef("b", "adj_lanes_left", "x")]
    assert checks.check_lanes("m:x", [], "maps/m__x.pb")[0].check == "no_lanes"


def test_quarantine_by_map_and_orphans() -> None:
    defects = [
        checks.Defect("maps/m__1.pb", None, None, "m:1", "no_lanes", "no lanes"),
        checks.Defect("frames.parquet", 3, "ghost", None, "unknown_session", "orphan"),
    ]
    out = checks.quarantine(defects, ["a", "b"], {"a": {"m:1"}, "b": {"m:2"}})
    assert list(out["status"]) == ["quarantined", "ok"] and "no_lanes" in out["reason"].iat[0]


# --------------------------------------------------------------------------------------------- the CLI


def test_cli_valid_folder_passes_and_rerun_is_a_no_op(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "out"
    assert run_cli(monkeypatch, logs, root) == 0
    art = validate_dir(root)
    for name in ("report.md", "defects.parquet", "sessions.parquet", "manifest.json", "COMPLETE"):
        assert (art / name).is_file(), name
    summary = json.loads((art / "manifest.json").read_text())["summary"]
    assert summary["usable"] is True and summary["usable_sessions"] == 3 and summary["defects_by_check"] == {}
    assert summary["source"] == str(logs.resolve())
    sessions = pd.read_parquet(art / "sessions.parquet")
    assert list(sessions["status"]) == ["ok"] * 3
    assert "**Usable**" in (art / "report.md").read_text()

    stamp = (art / "manifest.json").stat().st_mtime_ns, (art / "COMPLETE").stat().st_mtime_ns
    assert run_cli(monkeypatch, logs, root) == 0
    assert validate_dir(root) == art
    assert ((art / "manifest.json").stat().st_mtime_ns, (art / "COMPLETE").stat().st_mtime_ns) == stamp

    # a changed folder is a new artifact and is checked again
    undecodable_frame(logs)
    assert run_cli(monkeypatch, logs, root) == 0
    arts = sorted(p for p in (root / "validate").iterdir() if not p.name.startswith("."))
    assert len(arts) == 2
    new = next(p for p in arts if p != art)
    new_sessions = pd.read_parquet(new / "sessions.parquet").set_index("session_id")
    assert new_sessions.at["s2", "status"] == "quarantined"
    defects = pd.read_parquet(new / "defects.parquet")
    assert list(defects["check"]) == ["undecodable_frame"] and defects["file"].iat[0] == "frames.parquet"
    report = (new / "report.md").read_text()
    assert "undecodable_frame" in report and "s2" in report


def test_cli_unusable_folder_exits_1_with_one_line(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    (logs / "cameras.parquet").unlink()
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "report.md" in err[0] and "structural" in err[0]
    assert "Traceback" not in err[0]


def test_cli_all_sessions_quarantined_exits_1(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    _edit_ego(logs, lambda df: df.assign(road_type="autobahn"))
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no usable session" in err[0] and "report.md" in err[0]
    sessions = pd.read_parquet(validate_dir(tmp_path / "out") / "sessions.parquet")
    assert set(sessions["status"]) == {"quarantined"}


def test_cli_folder_without_sessions_table(
    logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    (logs / "sessions.parquet").unlink()
    assert run_cli(monkeypatch, logs, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sessions.parquet" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "out" / "validate").exists() or not any(
        p for p in (tmp_path / "out" / "validate").iterdir() if not p.name.startswith(".")
    )


@pytest.mark.parametrize("kind", ["file", "missing"])
def test_cli_source_not_a_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str], kind: str
) -> None:
    source = tmp_path / "logs.txt"
    if kind == "file":
        source.write_text("not a folder")
    assert run_cli(monkeypatch, source, tmp_path / "out") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0] and "Traceback" not in err[0]


def test_cli_without_source_needs_the_generate_artifact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    assert run_cli(monkeypatch, None, tmp_path / "out", "profile=test") == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "e2e-scale generate" in err[0]
