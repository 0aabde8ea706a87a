"""`format=av2`: Argoverse 2 sensor logs in the dataset's documented on-disk layout, read with av2.

The fixture log has 20 s of 20 Hz poses in Pittsburgh's city frame, a vector map crop with an oncoming
left neighbour (as AV2 links them), parallel lanes without neighbour links, a turn-only lane with a single
successor, a successor outside the crop and a bike lane, and the three front ring cameras at 20 Hz with
their calibration. A second log has poses and map only.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from _import_helpers import NEEDS_ISSUE14, artifact, assert_contract_schema, downstream, manifest, run
from e2e_scale.geo.frames import haversine_m
from e2e_scale.importers.av2 import euler_from_ego_cam
from e2e_scale.logs import io

pytest.importorskip("av2", reason="format=av2 needs the av2 package: pip install -e '.[av2]'")


CITY_START = np.array([1000.0, 2000.0])  # where the fixture's road lies in the PIT city frame [m]
SPEED = 7.0
POSE_HZ = 20.0
SECONDS = 20.0
T0_NS = 315_966_265_659_927_000  # AV2's shifted sensor clock (1980 if read as a date)
CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RING = {"ring_front_center": 0.0, "ring_front_left": np.pi / 4, "ring_front_right": -np.pi / 4}


def _pts(xy: np.ndarray) -> list[dict]:
    return [{"x": float(x), "y": float(y), "z": 0.0} for x, y in xy + CITY_START]


def _lane(lane_id: int, center: np.ndarray, kind: str = "VEHICLE", **links) -> dict:
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return {
        "id": lane_id,
        "is_intersection": False,
        "lane_type": kind,
        "left_lane_boundary": _pts(center + 1.75 * normal),
        "right_lane_boundary": _pts(center - 1.75 * normal),
        "left_lane_mark_type": "DASHED_WHITE",
        "right_lane_mark_type": "SOLID_WHITE",
        "successors": links.get("successors", []),
        "predecessors": links.get("predecessors", []),
        "left_neighbor_id": links.get("left"),
        "right_neighbor_id": links.get("right"),
    }


def _line(p0: tuple[float, float], p1: tuple[float, float], n: int = 12) -> np.ndarray:
    return np.column_stack([np.linspace(p0[0], p1[0], n), np.linspace(p0[1], p1[1], n)])


def write_map(folder: Path, log_id: str) -> None:
    arc = np.column_stack(
        [100 + 20 * np.cos(np.linspace(np.pi / 2, 0, 12)), -20 + 20 * np.sin(np.linspace(np.pi / 2, 0, 12))]
    )
    lanes = [
        _lane(100, _line((0, 0), (100, 0)), successors=[101, 102], left=200),  # 200 is oncoming
        _lane(101, _line((100, 0), (200, 0)), predecessors=[100]),
        _lane(102, arc, successors=[103]),  # right turn only: one successor; predecessor left out
        _lane(103, _line((120, -20), (120, -80)), predecessors=[102]),
        _lane(200, _line((100, 3.5), (0, 3.5)), right=100),
        _lane(300, _line((0, -3.5), (100, -3.5)), successors=[999]),  # parallel, unlinked; 999 not here
        _lane(400, _line((0, -6.5), (100, -6.5)), kind="BIKE"),
    ]
    data = {
        "lane_segments": {str(lane["id"]): lane for lane in lanes},
        "drivable_areas": {
            "1": {"id": 1, "area_boundary": _pts(np.array([[-5, -9], [205, -9], [205, 6], [-5, 6]]))}
        },
        "pedestrian_crossings": {},
    }
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"log_map_archive_{log_id}____PIT_city_77093.json").write_text(json.dumps(data))


def _quat(m: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(m).as_quat()
    return [w, x, y, z]


def write_log(split: Path, log_id: str, cameras: bool) -> Path:
    log = split / log_id
    log.mkdir(parents=True)
    t = np.arange(0, SECONDS + 1e-9, 1 / POSE_HZ)
    x = SPEED * t
    q = _quat(np.eye(3))
    pd.DataFrame(
        {
            "timestamp_ns": T0_NS + np.round(t * 1e9).astype(np.int64),
            "qw": q[0],
            "qx": q[1],
            "qy": q[2],
            "qz": q[3],
            "tx_m": CITY_START[0] + x,
            "ty_m": CITY_START[1],
            "tz_m": 0.0,
        }
    ).to_feather(log / "city_SE3_egovehicle.feather")
    write_map(log / "map", log_id)
    if not cameras:
        return log
    (log / "calibration").mkdir()
    names = list(RING)
    pd.DataFrame(
        {
            "sensor_name": names,
            "fx_px": 1773.0,
            "fy_px": 1773.0,
            "cx_px": [775.0, 1024.0, 1024.0],
            "cy_px": [1024.0, 775.0, 775.0],
            "k1": -0.25,
            "k2": -0.05,
            "k3": 0.0,
            "height_px": [2048, 1550, 1550],
            "width_px": [1550, 2048, 2048],
        }
    ).to_feather(log / "calibration" / "intrinsics.feather")
    rot = {n: Rotation.from_euler("z", yaw).as_matrix() @ CAM_AXES for n, yaw in RING.items()}
    quats = np.array([_quat(rot[n]) for n in names])
    pd.DataFrame(
        {
            "sensor_name": names,
            "qw": quats[:, 0],
            "qx": quats[:, 1],
            "qy": quats[:, 2],
            "qz": quats[:, 3],
            "tx_m": 1.6,
            "ty_m": [0.0, 0.5, -0.5],
            "tz_m": 1.4,
        }
    ).to_feather(log / "calibration" / "egovehicle_SE3_sensor.feather")
    for n, height, width in zip(names, [2048, 1550, 1550], [1550, 2048, 2048], strict=True):
        # one flat image of the calibration's size (AV2's front camera is portrait), written for every stamp
        jpg = cv2.imencode(".jpg", np.full((height, width, 3), 128, np.uint8))[1].tobytes()
        folder = log / "sensors" / "cameras" / n
        folder.mkdir(parents=True)
        for k in range(int(SECONDS * POSE_HZ) + 1):  # 20 Hz images, 7 ms after the poses (as AV2's lag)
            (folder / f"{T0_NS + round(k / POSE_HZ * 1e9) + 7_000_000}.jpg").write_bytes(jpg)
    return log


LOG_A = "0c6e62d7-bdfa-3061-8d3d-03b13aa21f68"
LOG_B = "b2d9d8a5-847b-3c3b-aed1-c414319d20af"


@pytest.fixture(scope="module")
def av2_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("av2") / "sensor"
    write_log(root / "val", LOG_A, cameras=True)
    return root


@pytest.fixture(scope="module")
def imported(av2_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("root")
    mp = pytest.MonkeyPatch()
    try:
        assert (
            run(mp, "import", "format=av2", f"source={av2_root}", f"paths.root={out}", "importer.workers=1")
            == 0
        )
    finally:
        mp.undo()
    return out, artifact(out, "import")


def test_camera_angles_follow_the_rigs_convention() -> None:
    from e2e_scale.world.camera import Camera, _ego_from_cam

    cam = Camera(
        "left", 64, 32, 50.0, 50.0, 32.0, 16.0, 1.0, 0.3, 1.5, yaw_rad=0.7, pitch_rad=0.1, roll_rad=-0.05
    )
    assert np.allclose(euler_from_ego_cam(_ego_from_cam(cam)), (0.7, 0.1, -0.05))


def test_av2_log_becomes_a_session_with_map_and_cameras(imported: tuple[Path, Path]) -> None:
    from av2.geometry.utm import CityName, convert_city_coords_to_wgs84

    _out, log_dir = imported
    assert_contract_schema(log_dir)
    sessions = pd.read_parquet(log_dir / "sessions.parquet")
    assert sessions["session_id"].tolist() == [LOG_A]
    s = sessions.iloc[0]
    assert s["map_id"] == f"av2:{LOG_A}" and s["region"] == "PIT" and s["country"] == "US"
    assert pd.isna(s["start_time_utc"])  # AV2's clock is shifted: no date is invented
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    assert len(ego) == 201 and np.allclose(np.diff(ego["timestamp_s"]), 0.1)
    assert np.allclose(ego["speed_mps"], SPEED, atol=1e-6) and np.allclose(ego["heading"], 0.0)
    assert np.allclose(ego["x"], CITY_START[0] + SPEED * ego["timestamp_s"]) and np.allclose(ego["y"], 2000.0)
    expect = convert_city_coords_to_wgs84(ego[["x", "y"]].to_numpy()[::50], CityName.PIT)
    assert np.allclose(ego[["lat", "lon"]].to_numpy()[::50], expect)
    steps = haversine_m(
        ego["lat"][:-1].to_numpy(),
        ego["lon"][:-1].to_numpy(),
        ego["lat"][1:].to_numpy(),
        ego["lon"][1:].to_numpy(),
    )
    # UTM scale (0.9997 here) against haversine on a sphere (0.25 % short east-west at 40 deg N)
    assert np.allclose(steps, SPEED / 10, rtol=5e-3)
    cams = pd.read_parquet(log_dir / "cameras.parquet").set_index("camera")
    assert sorted(cams.index) == ["front", "left", "right"]
    assert cams.loc["front", "width"] == 1550 and cams.loc["left", "width"] == 2048
    assert cams["yaw_rad"].to_dict() == pytest.approx({"front": 0.0, "left": np.pi / 4, "right": -np.pi / 4})
    assert np.allclose(cams["pitch_rad"], 0.0) and cams.loc["left", "y_m"] == 0.5
    frames = pd.read_parquet(log_dir / "frames.parquet")
    assert len(frames) == 3 * 201 and set(frames["camera"]) == {"front", "left", "right"}
    assert all((log_dir / p).is_file() for p in frames["path"])


def test_av2_vector_map_keeps_the_crop_and_drops_oncoming_neighbours(imported: tuple[Path, Path]) -> None:
    _out, log_dir = imported
    vm = io.load_vector_map(io.map_file(log_dir, f"av2:{LOG_A}"))
    lanes = {lane.id: lane for lane in vm.lanes}
    assert set(lanes) == {"100", "101", "102", "103", "200", "300"}  # the bike lane is left out
    assert not lanes["100"].adj_lanes_left and not lanes["200"].adj_lanes_right  # oncoming
    assert lanes["100"].next_lanes == {"101", "102"} and lanes["102"].next_lanes == {"103"}
    assert lanes["102"].prev_lanes == {"100"}  # completed from 100's successors
    assert lanes["300"].next_lanes == {"999"} and not lanes["300"].adj_lanes_left
    centre = lanes["100"].center.points
    assert (
        np.allclose(centre[:, 1], CITY_START[1]) and np.hypot(*np.diff(centre[:, :2], axis=0).T).max() <= 1.0
    )
    summary = manifest(log_dir)["summary"]
    assert summary["dropped_or_repaired"] == {
        "lane_refs_outside_map": 1,
        "lane_segments_not_for_vehicles": 1,
        "oncoming_neighbours_dropped": 2,
        "predecessors_completed": 1,
    }
    assert "Argoverse 2" in summary["dataset_version"] and "val" in summary["dataset_version"]
    assert "CC BY-NC-SA" in summary["license"]


def test_av2_log_without_cameras_is_a_pose_only_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "sensor"
    write_log(src / "train", LOG_B, cameras=False)
    assert (
        run(
            monkeypatch,
            "import",
            "format=av2",
            f"source={src}",
            f"paths.root={tmp_path}",
            "importer.workers=1",
        )
        == 0
    )
    log_dir = artifact(tmp_path, "import")
    assert_contract_schema(log_dir)
    assert (log_dir / "maps.parquet").exists()
    for absent in ("frames.parquet", "frames", "cameras.parquet"):
        assert not (log_dir / absent).exists()


def test_av2_folder_without_logs_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    (tmp_path / "empty").mkdir()
    assert (
        run(monkeypatch, "import", "format=av2", f"source={tmp_path / 'empty'}", f"paths.root={tmp_path}")
        == 1
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "city_SE3_egovehicle.feather" in err[0]


@NEEDS_ISSUE14
def test_av2_import_validate_split_label_train(
    imported: tuple[Path, Path], av2_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, _log = imported
    fmt = ["format=av2", f"source={av2_root}"]
    done = downstream(monkeypatch, out, fmt)
    assert (pd.read_parquet(done["validate"] / "sessions.parquet")["status"] == "ok").all()
    # and on to train on the three ring cameras (a 20 s log: a ladder of 18 s)
    common = [f"paths.root={out}", "profile=test", *fmt, "ladder.min_hours=0.005", "ladder.max_hours=0.005"]
    assert run(monkeypatch, "make-splits", *common) == 0
    train = ["cameras=three", "dataset.name=0.005h", "dataset.hours=0.005", "model.planner_width=64"]
    train += ["train.batch_size=4", "train.max_steps=1", "train.progress=false"]
    train += ["train.image_width=96", "train.image_height=36"]  # the ring's portrait front, landscape sides
    assert run(monkeypatch, "train", *common, *train) == 0
    doc = manifest(artifact(out, "train"))
    assert doc["summary"]["total_steps"] == 1 and doc["summary"]["cameras"] == 3
    assert doc["counts"]["samples"] > 0 and doc["counts"]["excluded_missing_camera"] == 0


def test_sharded_av2_import_with_frames_equals_the_whole_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / "sensor"
    write_log(src / "val", LOG_A, cameras=True)
    write_log(src / "val", LOG_B, cameras=True)
    base = ["import", "format=av2", f"source={src}"]
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'whole'}", "importer.workers=1") == 0
    for i in range(2):
        assert (
            run(
                monkeypatch,
                *base,
                f"paths.root={tmp_path / 'parts'}",
                "shards=2",
                f"shard={i}",
                "importer.workers=1",
            )
            == 0
        )
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'parts'}", "shards=2") == 0
    whole, merged = artifact(tmp_path / "whole", "import"), artifact(tmp_path / "parts", "import")
    assert whole.name == merged.name
    for table in (
        "sessions.parquet",
        "ego_states.parquet",
        "frames.parquet",
        "maps.parquet",
        "cameras.parquet",
    ):
        pd.testing.assert_frame_equal(pd.read_parquet(whole / table), pd.read_parquet(merged / table))
    frames = pd.read_parquet(merged / "frames.parquet")
    assert len(frames) == 2 * 3 * 201 and all((merged / p).is_file() for p in frames["path"])
    assert sorted(p.name for p in (merged / "maps").iterdir()) == sorted(
        io.map_file(merged, f"av2:{log}").name for log in (LOG_A, LOG_B)
    )
    assert not list((tmp_path / "parts" / "import").glob(".parts-*"))  # parts removed after the merge


def test_av2_damaged_map_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    log = write_log(tmp_path / "sensor" / "val", LOG_B, cameras=False)
    (map_json,) = (log / "map").glob("log_map_archive_*.json")
    map_json.write_text(json.dumps({"lane_segments": {"1": {"id": 1}}, "drivable_areas": {}}))
    args = [
        "import",
        "format=av2",
        f"source={tmp_path / 'sensor'}",
        f"paths.root={tmp_path}",
        "importer.workers=1",
    ]
    assert run(monkeypatch, *args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and map_json.name in err[0] and "not an AV2 vector map" in err[0]
    assert not [p for p in (tmp_path / "import").iterdir() if (p / "COMPLETE").exists()]
