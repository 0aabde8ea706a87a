"""Hand-built log folders: the validate tests' valid folder and its defects (tests/test_validate.py pins the
log contract with it; the real-logs, shard and chunk tests reuse it), and a pose-only folder of sessions and
ego states for the chunked readers."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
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


def pose_log_folder(folder: Path, reverse: bool = False) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A small log folder (sessions, 10 Hz ego states near Munich) without generate: seconds to write."""
    rng = np.random.default_rng(4)
    n, rows = 9, []
    for k in range(n):
        m = int(rng.integers(40, 400))
        heading = np.cumsum(rng.normal(0, 0.05, m)) + k
        step = rng.uniform(0.5, 3.0, m)  # [m] per 0.1 s
        north, east = np.cumsum(step * np.cos(heading)), np.cumsum(step * np.sin(heading))
        lat = 48.137 + (k % 3) * 0.002 + north / 111_200.0
        lon = 11.575 + east / 74_300.0
        if k == 4:
            lat[5:9] = np.nan  # NaN fixes are counted and skipped
        rows.append(
            pd.DataFrame(
                {
                    "session_id": f"s{k:02d}",
                    "state_index": np.arange(m, dtype=np.int32),
                    "timestamp_s": np.arange(m) * 0.1,
                    "lat": lat,
                    "lon": lon,
                    "road_type": rng.choice(["motorway", "urban", "rural"], m),
                    "speed_mps": step * 10.0,
                }
            )
        )
    ego = pd.concat(rows[::-1] if reverse else rows, ignore_index=True)
    sessions = pd.DataFrame(
        {
            "session_id": [f"s{k:02d}" for k in range(n)],
            "region": "munich",
            "start_time_utc": pd.Timestamp("2024-06-01 10:00", tz="UTC") + pd.to_timedelta(np.arange(n), "h"),
            "road_surface": ["dry", "wet", "snow"] * 3,
        }
    )
    folder.mkdir(parents=True, exist_ok=True)
    pq.write_table(
        pa.Table.from_pandas(ego, preserve_index=False), folder / "ego_states.parquet", row_group_size=50
    )
    sessions.to_parquet(folder / "sessions.parquet", index=False)
    return sessions, ego
