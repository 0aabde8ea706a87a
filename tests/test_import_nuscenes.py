"""`format=nuscenes`: a tiny nuScenes dataset in the devkit's layout (tests/_nuscenes_fixture.py), read with
nuscenes-devkit: the conversions on their own, the imported log folder, bad input, and the chain
import -> validate -> split -> label -> make-splits -> train on its three front cameras.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import _nuscenes_fixture as nf
from _import_helpers import NEEDS_ISSUE14, artifact, assert_contract_schema, downstream, manifest, run
from e2e_scale.errors import UserError
from e2e_scale.geo.frames import haversine_m, wgs84_to_local
from e2e_scale.logs import io

pytest.importorskip(
    "nuscenes.map_expansion.map_api", reason="format=nuscenes needs nuscenes-devkit (make setup installs it)"
)

from e2e_scale.importers import nuscenes as nu
from e2e_scale.importers import nuscenes_tables as nt

SCENES = 4
ARGS = ["format=nuscenes", "importer.workers=1"]


@pytest.fixture(scope="module")
def nusc_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return nf.write_dataset(tmp_path_factory.mktemp("nuscenes") / "nuscenes", scenes=SCENES)


@pytest.fixture(scope="module")
def imported(nusc_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("root")
    mp = pytest.MonkeyPatch()
    try:
        assert run(mp, "import", *ARGS, f"source={nusc_root}", f"paths.root={out}") == 0
    finally:
        mp.undo()
    return out, artifact(out, "import")


# ------------------------------------------------------------------------------ conversions on their own


def test_poses_to_latlon_follow_the_devkit_and_round_trip() -> None:
    from nuscenes.scripts.export_poses import derive_latlon
    from pyquaternion import Quaternion

    x, y = np.array([310.0, 1200.0, 2900.0]), np.array([500.0, 40.0, 2100.0])
    lat, lon = nu.global_to_wgs84("boston-seaport", x, y)
    poses = [{"timestamp": 0, "translation": [a, b, 0.0]} for a, b in zip(x, y, strict=True)]
    ref = derive_latlon("boston-seaport", poses)  # the devkit's own (scalar) conversion
    assert np.allclose(lat, [r["latitude"] for r in ref], atol=1e-10)
    assert np.allclose(lon, [r["longitude"] for r in ref], atol=1e-10)
    lat0, lon0 = nu.reference_coordinate("boston-seaport")
    assert (lat0, lon0) == pytest.approx((42.336849169438615, -71.05785369873047))
    # back on the tangent plane at the origin (what validate checks): the devkit's sphere is 0.11 % larger
    bx, by = wgs84_to_local(lat, lon, lat0, lon0)
    assert np.allclose(bx, x, rtol=2e-3, atol=0.5) and np.allclose(by, y, rtol=2e-3, atol=0.5)
    assert np.allclose(haversine_m(lat0, lon0, lat, lon), np.hypot(x, y) * 6_371_008.8 / 6_378_137.0)
    wxyz = np.array([list(Quaternion(axis=[0, 0, 1], angle=a)) for a in (0.3, -2.0, 3.0)])
    assert np.allclose(nu.quaternion_yaw(wxyz), [Quaternion(q).yaw_pitch_roll[0] for q in wxyz])


def test_twelve_hz_images_go_to_their_nearest_ten_hz_state() -> None:
    states = np.arange(0, 2_000_001, 100_000)  # 10 Hz over 2 s [us]
    images = 7_000 + np.round(np.arange(25) * 1e6 / 12).astype(np.int64)  # 12 Hz, 7 ms late
    which = nu.assign_frames(images, states, 0.05)
    assert (which >= 0).all() and len(set(which.tolist())) == len(states)  # none shared, none missing
    assert np.abs(images[which] - states).max() <= 1e6 / 24 + 7_000  # half a camera period (+ the lag)
    expect = np.array([np.abs(images - s).argmin() for s in states])
    assert (which == expect).all()
    gap = nu.assign_frames(images[images > 1_000_000], states, 0.05)  # no image in the first second
    assert (gap[states < 950_000] == -1).all() and (gap[states >= 1_100_000] >= 0).all()
    assert (nu.assign_frames(np.array([], np.int64), states, 0.05) == -1).all()


def test_calibration_becomes_the_rigs_yaw_and_intrinsics() -> None:
    from scipy.spatial.transform import Rotation

    yaw, lateral, _ = nf.CAMERAS["CAM_FRONT_LEFT"]
    m = Rotation.from_euler("ZY", [yaw, 0.1]).as_matrix() @ nf.CAM_AXES  # pitched down 0.1 rad
    calib = {"camera_intrinsic": nf.K, "rotation": nf._wxyz(m), "translation": [1.7, lateral, 1.51]}
    row = nu.camera_row("left", "CAM_FRONT_LEFT", calib, 1600, 900)
    assert row["yaw_rad"] == pytest.approx(np.radians(55.0)) and row["pitch_rad"] == pytest.approx(0.1)
    assert row["roll_rad"] == pytest.approx(0.0, abs=1e-9)
    assert (row["fx"], row["cx"], row["cy"], row["width"], row["y_m"]) == (50.6, 32.0, 18.0, 1600, 0.5)


# ------------------------------------------------------------------------------------ the imported folder


def test_scenes_become_sessions_with_maps_and_cameras(imported: tuple[Path, Path]) -> None:
    _out, log_dir = imported
    assert_contract_schema(log_dir)
    sessions = pd.read_parquet(log_dir / "sessions.parquet")
    assert sessions["session_id"].tolist() == [f"scene-{k:04d}" for k in range(1, SCENES + 1)]
    s = sessions.iloc[0]
    assert (sessions["map_id"] == "nuscenes:boston-seaport").all()  # one map per location, not per scene
    assert s["region"] == "boston-seaport" and s["country"] == "US"
    assert s["start_time_utc"] == pd.Timestamp(nf.T0_US, unit="us", tz="UTC")  # real Unix time
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    one = ego[ego["session_id"] == "scene-0001"]
    assert len(one) == 201 and np.allclose(np.diff(one["timestamp_s"]), 0.1)  # 20 Hz lidar poses -> 10 Hz
    assert np.allclose(one["x"], nf.START_X + nf.SPEED * one["timestamp_s"]) and np.allclose(one["y"], 500.0)
    assert np.allclose(one["speed_mps"], nf.SPEED, atol=1e-6) and np.allclose(one["heading"], 0.0)
    steps = haversine_m(
        *(one[c].to_numpy()[:-1] for c in ("lat", "lon")), *(one[c].to_numpy()[1:] for c in ("lat", "lon"))
    )
    assert np.allclose(steps, nf.SPEED / 10 * 6_371_008.8 / 6_378_137.0, rtol=1e-4)
    cams = pd.read_parquet(log_dir / "cameras.parquet").set_index("camera")
    assert sorted(cams.index) == ["front", "left", "right"] and set(cams["source_camera"]) == set(nf.CAMERAS)
    assert cams["yaw_rad"].to_dict() == pytest.approx(
        {"front": 0.0, "left": np.radians(55.0), "right": np.radians(-55.0)}
    )
    frames = pd.read_parquet(log_dir / "frames.parquet")
    assert (
        len(frames) == 3 * 201 * SCENES
        and not frames.duplicated(["session_id", "state_index", "camera"]).any()
    )
    assert all((log_dir / p).is_file() for p in frames["path"])
    summary = manifest(log_dir)["summary"]
    assert summary["dropped_or_repaired"] == {
        "images_nearest_no_state": 3 * 40 * SCENES,  # 241 images at 12 Hz against 201 states
        "lane_refs_outside_map": 1,  # counted once for the location's map, not per scene
        "oncoming_neighbours_dropped": 2,
    }
    assert summary["dataset_version"].startswith(
        "nuScenes v1.0-mini (4 scenes); map expansion boston-seaport v1.3"
    )
    assert "CC BY-NC-SA" in summary["license"]


def test_location_map_keeps_connectivity_and_derives_neighbours(imported: tuple[Path, Path]) -> None:
    _out, log_dir = imported
    assert sorted(p.name for p in (log_dir / "maps").iterdir()) == [
        io.map_file(log_dir, "nuscenes:boston-seaport").name
    ]
    vec_map = io.load_vector_map(io.map_file(log_dir, "nuscenes:boston-seaport"))
    lanes = {lane.id: lane for lane in vec_map.lanes}
    roads = {f"lane-{k}{s}" for k in range(SCENES) for s in "ab"} | {f"conn-{k}c" for k in range(SCENES)}
    assert set(lanes) == roads | {"conn-0t", "lane-0r", "lane-0o", "lane-1p", "lane-2n", "lane-3n"}
    assert lanes["lane-0a"].next_lanes == {"conn-0c", "conn-0t"}
    assert lanes["conn-0t"].next_lanes == {"lane-0r"} and lanes["lane-0r"].prev_lanes == {"conn-0t"}
    assert lanes["lane-0b"].next_lanes == {"conn-far"}  # a lane the expansion lacks: kept as stated, counted
    assert not lanes["lane-0a"].adj_lanes_right and not lanes["lane-0o"].adj_lanes_right  # oncoming
    turn = lanes["conn-0t"].center.points[:, :2]  # the arcline path: a quarter circle of radius 10 m
    assert np.allclose(np.hypot(turn[:, 0] - 400.0, turn[:, 1] - 490.0), 10.0, atol=0.05)  # mm-stored
    assert np.allclose(turn[-1], [410.0, 490.0], atol=0.05) and len(turn) > 15
    assert np.hypot(*np.diff(turn, axis=0).T).max() <= 1.0
    assert not lanes["lane-1a"].adj_lanes_left and not lanes["lane-1p"].adj_lanes_right  # parallel, unlinked
    assert lanes["lane-2a"].adj_lanes_left == {"lane-2n"} and lanes["lane-2n"].adj_lanes_right == {"lane-2a"}
    maps = pd.read_parquet(log_dir / "maps.parquet").set_index("map_id")
    assert maps.index.tolist() == ["nuscenes:boston-seaport"]
    assert maps.loc["nuscenes:boston-seaport", "origin_lat"] == pytest.approx(42.336849169438615)


def test_location_without_map_expansion(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    src = nf.write_dataset(tmp_path / "nuscenes", scenes=1, singapore=True)
    base = ["import", *ARGS, f"source={src}", f"paths.root={tmp_path}"]
    assert run(monkeypatch, *base) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and "singapore-onenorth.json is missing" in err[0]
        and "format.maps=where_present" in err[0]
    )
    assert run(monkeypatch, *base, "format.maps=where_present") == 0
    log_dir = artifact(tmp_path, "import")
    assert_contract_schema(log_dir)
    sessions = pd.read_parquet(log_dir / "sessions.parquet").set_index("session_id")
    assert sessions.loc["scene-0001", "map_id"] == "nuscenes:boston-seaport"
    assert pd.isna(sessions.loc["scene-0002", "map_id"]) and sessions.loc["scene-0002", "country"] == "SG"
    ego = pd.read_parquet(log_dir / "ego_states.parquet").query("session_id == 'scene-0002'")
    assert ego["x"].iloc[0] == 0.0 and ego["y"].iloc[0] == 0.0  # the session frame at its first state
    assert np.allclose(ego["x"], nf.SPEED * ego["timestamp_s"], rtol=2e-3)
    assert manifest(log_dir)["summary"]["dropped_or_repaired"]["sessions_without_map_expansion"] == 1


def test_a_scene_without_lidar_takes_cam_front_poses(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A pose-only import reads the lidar's rows first; a scene without them gets CAM_FRONT's poses."""
    src = nf.write_dataset(tmp_path / "nuscenes", scenes=2)
    table = src / nf.VERSION / "sample_data.json"
    rows = json.loads(table.read_text())
    table.write_text(json.dumps([r for r in rows if not r["token"].startswith("scene-0002-LIDAR_TOP")]))
    pose_only = [*ARGS, f"source={src}", f"paths.root={tmp_path}", "format.cameras=false"]
    assert run(monkeypatch, "import", *pose_only) == 0
    ego = pd.read_parquet(artifact(tmp_path, "import") / "ego_states.parquet")
    for scene, (lo, hi) in {"scene-0001": (19.9, 20.0), "scene-0002": (19.8, 20.0)}.items():
        track = ego.query("session_id == @scene")
        assert lo <= track["timestamp_s"].iloc[-1] <= hi, scene  # 20 s of lidar, 19.9 s of 12 Hz camera
        assert np.allclose(np.diff(track["x"]), nf.SPEED / 10.0, rtol=1e-6), scene


@pytest.mark.parametrize(
    ("damage", "expect"),
    [
        ("not_a_root", "is not a nuScenes root"),
        ("other_version", "set format.version=v1.0-trainval"),
        ("missing_table", "sample_data.json is missing"),
    ],
)
def test_bad_folders_are_one_line(
    damage: str, expect: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    src = tmp_path / "nuscenes"
    if damage == "not_a_root":
        (src / "CAM_FRONT").mkdir(parents=True)
    else:
        nf.write_dataset(src, scenes=1, seconds=2.0)
        if damage == "other_version":
            shutil.move(src / nf.VERSION, src / "v1.0-trainval")
        else:
            (src / nf.VERSION / "sample_data.json").unlink()
    assert run(monkeypatch, "import", *ARGS, f"source={src}", f"paths.root={tmp_path}") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err
    assert not (tmp_path / "import").exists() or not any((tmp_path / "import").glob("*/COMPLETE"))


def test_missing_camera_blob_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    src = nf.write_dataset(tmp_path / "nuscenes", scenes=1, seconds=2.0)
    sd = json.loads((src / nf.VERSION / "sample_data.json").read_text())
    gone = next(r["filename"] for r in sd if "CAM_FRONT_LEFT" in r["filename"])
    (src / gone).unlink()
    assert run(monkeypatch, "import", *ARGS, f"source={src}", f"paths.root={tmp_path}") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and Path(gone).name in err[0] and "format.cameras=false" in err[0]
    assert (
        run(monkeypatch, "import", *ARGS, f"source={src}", f"paths.root={tmp_path}", "format.cameras=false")
        == 0
    )
    assert not (artifact(tmp_path, "import") / "frames.parquet").exists()


# ------------------------------------------------------------------------------------------- the chain


@NEEDS_ISSUE14
def test_nuscenes_import_validate_split_label_train(
    imported: tuple[Path, Path], nusc_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, _log = imported
    # four 20 s scenes on four roads: four clusters, one each for val and test; a ladder of 18 s and 36 s
    fmt = [
        *ARGS,
        f"source={nusc_root}",
        "split.ratios.train=0.5",
        "split.ratios.val=0.25",
        "split.ratios.test=0.25",
    ]
    fmt += ["ladder.min_hours=0.005", "ladder.max_hours=0.01"]
    done = downstream(monkeypatch, out, fmt)
    assert (pd.read_parquet(done["validate"] / "sessions.parquet")["status"] == "ok").all()
    labels = pd.read_parquet(done["label"] / "labels.parquet")
    assert (labels["status"] == "labelled").mean() > 0.8  # the location's map holds every scene's lanes
    common = [f"paths.root={out}", "profile=test", *fmt]
    assert run(monkeypatch, "make-splits", *common) == 0
    train = ["cameras=three", "dataset.name=0.005h", "dataset.hours=0.005", "model.planner_width=64"]
    train += ["train.batch_size=4", "train.max_steps=1", "train.progress=false"]
    assert run(monkeypatch, "train", *common, *train) == 0
    run_dir = artifact(out, "train")
    doc = manifest(run_dir)
    assert doc["summary"]["total_steps"] == 1 and doc["summary"]["cameras"] == 3
    assert doc["counts"]["samples"] > 0 and doc["counts"]["excluded_missing_camera"] == 0


def test_sharded_nuscenes_import_equals_the_whole_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = nf.write_dataset(tmp_path / "nuscenes", scenes=3, seconds=3.0)
    base = ["import", *ARGS, f"source={src}"]
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'whole'}") == 0
    for i in range(2):
        assert run(monkeypatch, *base, f"paths.root={tmp_path / 'parts'}", "shards=2", f"shard={i}") == 0
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'parts'}", "shards=2") == 0
    whole, merged = artifact(tmp_path / "whole", "import"), artifact(tmp_path / "parts", "import")
    assert whole.name == merged.name
    for table in ("sessions", "ego_states", "frames", "maps", "cameras"):
        pd.testing.assert_frame_equal(
            pd.read_parquet(whole / f"{table}.parquet"), pd.read_parquet(merged / f"{table}.parquet")
        )
    assert len(list((merged / "maps").iterdir())) == 1  # both parts wrote the location's map: one file
    stats = [manifest(art)["summary"]["dropped_or_repaired"] for art in (whole, merged)]
    assert stats[0] == stats[1]  # the map's counts once, though both parts built it
    assert all((merged / p).is_file() for p in pd.read_parquet(merged / "frames.parquet")["path"])


def test_array_discretisation_equals_the_devkits() -> None:
    """Every arcline shape, segments shorter than a step (the devkit enters one per step) and whole
    lanes of several paths: the devkit's poses to rounding."""
    from nuscenes.map_expansion.arcline_path_utils import discretize_lane

    from e2e_scale.importers.nuscenes_map import discretize_lane as fast

    rng = np.random.default_rng(0)
    shapes = ("LSL", "LSR", "RSL", "RSR", "LRL", "RLR")
    for k in range(300):
        lane = []
        for _ in range(int(rng.integers(1, 4))):
            lengths = rng.choice([0.0, 0.3, 2.0, 7.5, 40.0], size=3) * rng.uniform(0.5, 1.5, size=3)
            lengths[int(rng.integers(3))] += 1.0  # never a path of no length
            lane.append(
                {
                    "start_pose": [*rng.uniform(-500, 500, 2), float(rng.uniform(-np.pi, np.pi))],
                    "segment_length": [float(v) for v in lengths],
                    "radius": float(rng.choice([5.0, 30.0, 999.0])),
                    "shape": shapes[k % len(shapes)],
                }
            )
        res = float(rng.choice([0.5, 1.0, 2.0]))
        want = np.array(discretize_lane(lane, resolution_meters=res)).reshape(-1, 3)
        got = fast(lane, res)
        assert got.shape == want.shape
        np.testing.assert_allclose(got[:, :2], want[:, :2], rtol=0, atol=1e-9)
        dyaw = (got[:, 2] - want[:, 2] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(dyaw).max() < 1e-9
    assert fast([], 1.0).shape == (0, 3)


def test_import_database_is_the_devkits_without_the_annotations(tmp_path: Path) -> None:
    """The import's devkit database equals ``NuScenes()`` in every table it reads (records and the devkit's
    reverse index) and holds the annotation tables empty; given channels, it holds exactly the devkit's
    rows of those channels' sample_data and their ego poses; without the annotation files it still loads."""
    from nuscenes.nuscenes import NuScenes

    root = nf.write_dataset(tmp_path / "nusc", scenes=2, annotations=3, full_rig=True)
    full = NuScenes(version=nf.VERSION, dataroot=str(root), verbose=False)
    assert len(full.sample_annotation) == 3 * len(full.sample) and len(full.instance) == 6
    assert {r["channel"] for r in full.sample_data} >= {"RADAR_FRONT", "CAM_BACK", "LIDAR_TOP"}

    def without_boxes(rows: list[dict]) -> list[dict]:  # the devkit's reverse index lists each sample's boxes
        return [{**r, "anns": []} for r in rows]

    everything = nt.pose_tables_class()(version=nf.VERSION, dataroot=str(root), verbose=False)
    assert everything.sample_annotation == [] and everything.instance == []
    for table in full.table_names:
        if table in nt.UNREAD_TABLES:
            continue
        theirs = getattr(full, table)
        if table == "sample":
            theirs = without_boxes(theirs)
        elif table == "map":  # a MapMask object per record
            theirs = [{k: v for k, v in r.items() if k != "mask"} for r in theirs]
            assert [{k: v for k, v in r.items() if k != "mask"} for r in everything.map] == theirs
            continue
        assert getattr(everything, table) == theirs, table

    for cameras in (False, True):
        channels = nt.import_channels(cameras)
        ours = nt.pose_tables_class(channels)(version=nf.VERSION, dataroot=str(root), verbose=False)
        rows = [r for r in full.sample_data if r["channel"] in channels]
        assert {r["channel"] for r in rows} == {"LIDAR_TOP"} | (set(nt.CAMERAS) if cameras else set())
        assert ours.sample_data == rows
        assert ours.ego_pose == [full.get("ego_pose", r["ego_pose_token"]) for r in rows]
        want = [{**r, "data": {c: t for c, t in r["data"].items() if c in channels}} for r in full.sample]
        assert ours.sample == without_boxes(want)
        for r in rows[::97]:  # the devkit's getters on the kept rows
            assert ours.get("sample_data", r["token"]) == r
            assert ours.get("ego_pose", r["ego_pose_token"]) == full.get("ego_pose", r["ego_pose_token"])
    for table in nt.UNREAD_TABLES:
        (root / nf.VERSION / f"{table}.json").unlink()
    nu.NuScenesFormat(cameras=False).table_root(root)  # no error: they are not needed
    assert nt.pose_tables_class()(version=nf.VERSION, dataroot=str(root), verbose=False).instance == []


def test_rows_where_is_the_filtered_table_in_every_layout(tmp_path: Path, monkeypatch) -> None:
    """``rows_where`` returns exactly the rows a whole parse keeps, in order: on compact JSON and on the
    published tables' one-key-a-line layout without a whole parse; where a string holds a brace, by one."""
    whole = nt.read_table
    rows = [
        {"token": f"t{i}", "calibrated_sensor_token": f"c{i % 5}", "filename": f"sweeps/x/{i}.pcd", "n": i}
        for i in range(200)
    ]
    keep = {"c1", "c3"}
    want = [r for r in rows if r["calibrated_sensor_token"] in keep]
    odd = [dict(r) for r in rows]
    odd[7]["filename"] = "sweeps/{odd}/7.pcd"  # a brace inside a string: the bytes do not say flat
    odd[8]["filename"] = "sweeps/x}/8.pcd"
    for name, table, text in (
        ("compact", rows, json.dumps(rows)),
        ("published", rows, json.dumps(rows, indent=0)),
        ("odd", odd, json.dumps(odd, indent=0)),
        ("empty", [], "[]"),
    ):
        path = tmp_path / f"{name}.json"
        path.write_text(text)
        monkeypatch.setattr(nt, "read_table", whole if name == "odd" else None)  # None: no whole parse
        expected = [r for r in table if r["calibrated_sensor_token"] in keep]
        for block in (nt.TABLE_BLOCK_BYTES, 97, 1000):  # records across blocks, blocks within a record
            monkeypatch.setattr(nt, "TABLE_BLOCK_BYTES", block)
            assert nt.rows_where(path, "calibrated_sensor_token", keep) == expected, (name, block)
    assert want and nt.rows_where(tmp_path / "compact.json", "token", {"t3", "t199"}) == [rows[3], rows[199]]
    monkeypatch.setattr(nt, "read_table", whole)
    for text, keep_f in (  # what the scan must not take for flat records: each as the whole parse has it
        ('[{"f":"Y","n":{"f":"Z"}}]', {"Z"}),  # a nested object
        ('[{"f":"Y","f":"Y"},{"f":"Z","s":"{}"}]', {"Y"}),  # a key twice in one record
        ('[{"q\\"f":"Y","f":"Y"},{"f":"Z","s":"{}"}]', {"Y"}),  # a key ending in an escaped quote
        ('[{"f":"Y","v":NaN},{"f":"Z"}]', {"Y"}),  # json's NaN, which msgspec refuses
    ):
        (tmp_path / "odd.json").write_text(text)
        assert nt.rows_where(tmp_path / "odd.json", "f", keep_f) == [
            r for r in json.loads(text) if r["f"] in keep_f
        ], text
    monkeypatch.setattr(nt, "read_table", None)  # a real parser's cases, without a whole parse
    for text, keep_f in (
        ('[{"f":"a\\u00e9\\"","n":1}, {"f":"Z"}]', {'a\u00e9"'}),  # escapes in the value
        ('[{"n":{"f":"Y"},"f":"Z"}, {"f":"Y","l":[{"f":"Z"}]}]', {"Y"}),  # the key in nested objects
        ('[{"f":"A","f":"Y"},{"f":"Z"}]', {"Y"}),  # a key twice: the last, as json's
        (" \n[ ]\n", {"Y"}),
        (" " * 300 + '[{"f":"Y"}' + " " * 300 + ',{"f":"Z"}]', {"Y"}),  # whitespace over blocks of 97
    ):
        (tmp_path / "odd.json").write_text(text)
        for block in (nt.TABLE_BLOCK_BYTES, 97):
            monkeypatch.setattr(nt, "TABLE_BLOCK_BYTES", block)
            assert nt.rows_where(tmp_path / "odd.json", "f", keep_f) == [
                r for r in json.loads(text) if r["f"] in keep_f
            ], (text, block)
    monkeypatch.setattr(nt, "read_table", whole)
    installed = sys.modules["msgspec"]
    monkeypatch.setitem(sys.modules, "msgspec", None)  # not installed: json's whole parse, the same rows
    for block in (97, 1000):
        monkeypatch.setattr(nt, "TABLE_BLOCK_BYTES", block)
        assert nt.rows_where(tmp_path / "published.json", "calibrated_sensor_token", keep) == want
    monkeypatch.setitem(sys.modules, "msgspec", installed)
    for text in ('[{"f":"Y"},{"f":"Z"}', '[{"f":"Y"}] x'):  # cut off, trailing bytes: not a table
        (tmp_path / "odd.json").write_text(text)
        with pytest.raises(UserError, match=r"odd\.json: not a readable JSON table"):  # one line naming it
            nt.rows_where(tmp_path / "odd.json", "f", {"Y"})
    (tmp_path / "none.json").write_text("")
    with pytest.raises(UserError, match=r"none\.json"):
        nt.rows_where(tmp_path / "none.json", "token", {"t1"})
