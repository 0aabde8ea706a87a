"""`format=av2`: Argoverse 2 sensor logs in the dataset's documented on-disk layout, read with av2.

The fixture log has 20 s of 20 Hz poses in Pittsburgh's city frame, a vector map crop with an oncoming
left neighbour (as AV2 links them), parallel lanes without neighbour links, a turn-only lane with a single
successor, a successor outside the crop and a bike lane, and the three front ring cameras at 20 Hz with
their calibration. A second log has poses and map only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _av2_fixture import CITY_START, LOG_A, LOG_B, SPEED, write_log
from _import_helpers import NEEDS_ISSUE14, artifact, assert_contract_schema, downstream, manifest, run
from e2e_scale.geo.frames import haversine_m
from e2e_scale.importers.av2 import euler_from_ego_cam
from e2e_scale.logs import io

pytest.importorskip("av2", reason="format=av2 needs the av2 package: pip install -e '.[av2]'")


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
