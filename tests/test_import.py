"""`e2e-scale import`: the stage, its key and provenance, sharding, one-line errors, and `format=gnss`.

The GNSS fixture is written here: one trace at 5 Hz with an anonymised clock and alias column names
(CSV), one at 1 Hz with Unix times, speed and compass course (Parquet), and one with a dropout, a
repeated fix and a fix without position.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import (
    NEEDS_ISSUE14,
    artifact,
    assert_contract_schema,
    downstream,
    manifest,
    run,
)
from e2e_scale.geo.frames import EARTH_RADIUS_M, wgs84_to_local
from e2e_scale.importers.tracks import resample_track

LAT0, LON0 = 52.52, 13.40


def _north(t: np.ndarray, v: float, lat0: float = LAT0) -> np.ndarray:
    return lat0 + np.degrees(v * t / EARTH_RADIUS_M)


def write_gnss(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    # 5 Hz, 60 s north at 12 m/s, anonymised clock starting at 0, alias names
    t = np.arange(0, 60.0 + 1e-9, 0.2)
    pd.DataFrame({"timestamp": t, "latitude": _north(t, 12.0), "longitude": LON0}).to_csv(
        folder / "north_5hz.csv", index=False
    )
    # 1 Hz, 120 s east at 8 m/s, Unix time, speed and compass course (90 deg: east)
    t = np.arange(0, 121.0)
    east = LON0 + np.degrees(8.0 * t / (EARTH_RADIUS_M * np.cos(np.radians(LAT0 + 0.01))))
    pd.DataFrame(
        {"time_s": 1_718_000_000.0 + t, "lat": LAT0 + 0.01, "lon": east, "speed_mps": 8.0, "heading": 90.0}
    ).to_parquet(folder / "east_1hz.parquet")
    # 1 Hz with a 30 s dropout, a repeated fix and one without position
    t = np.concatenate([np.arange(0, 40.0), np.arange(70, 100.0)])
    lat = _north(t, 5.0, LAT0 + 0.02)
    df = pd.DataFrame({"time_s": t, "lat": lat, "lon": LON0})
    df = pd.concat([df, df.iloc[[5]]], ignore_index=True)
    df.loc[10, "lat"] = np.nan
    df.to_csv(folder / "gap.csv", index=False)
    return folder


@pytest.fixture(scope="module")
def gnss_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_gnss(tmp_path_factory.mktemp("gnss") / "traces")


@pytest.fixture(scope="module")
def gnss_import(gnss_source: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("root")
    mp = pytest.MonkeyPatch()
    try:
        assert run(mp, "import", "format=gnss", f"source={gnss_source}", f"paths.root={root}") == 0
    finally:
        mp.undo()
    return root, artifact(root, "import")


# ------------------------------------------------------------------------------------------ pure parts


@pytest.mark.parametrize("rate_hz", [1.0, 5.0, 20.0])
def test_resample_track_gives_10hz_states_with_the_sources_motion(rate_hz: float) -> None:
    t = np.arange(0, 30.0 + 1e-9, 1 / rate_hz)
    x, y = 10.0 * t * np.cos(0.5), 10.0 * t * np.sin(0.5)
    track = resample_track(t + 100.0, x, y)
    assert np.allclose(np.diff(track.timestamp_s), 0.1)
    assert len(track) == 301 and track.timestamp_s[0] == 0.0
    assert np.allclose(track.speed_mps, 10.0, atol=1e-6)
    assert np.allclose(track.heading, 0.5, atol=1e-9)
    assert np.allclose(track.accel_mps2, 0.0, atol=1e-6)


def test_resample_track_holds_heading_at_standstill() -> None:
    t = np.arange(0, 10.0)
    x = np.concatenate([np.zeros(5), np.arange(1, 6) * 5.0])  # parked, then drives south-east
    y = np.concatenate([np.zeros(5), -np.arange(1, 6) * 5.0])
    track = resample_track(t, x, y)
    parked = track.timestamp_s < 3.5
    assert np.allclose(track.heading[parked], -np.pi / 4, atol=0.05)  # the heading it drives off with


# --------------------------------------------------------------------------------------- gnss import


def test_gnss_import_writes_pose_only_mapless_logs(gnss_import: tuple[Path, Path]) -> None:
    _root, log_dir = gnss_import
    assert_contract_schema(log_dir)
    for absent in ("frames.parquet", "frames", "cameras.parquet", "maps.parquet", "maps"):
        assert not (log_dir / absent).exists(), absent
    sessions = pd.read_parquet(log_dir / "sessions.parquet").set_index("session_id")
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    assert sorted(sessions.index) == ["east_1hz", "gap-0", "gap-1", "north_5hz"]
    assert sessions["map_id"].isna().all() and ego["map_id"].isna().all()
    assert set(ego["road_type"]) == {"unknown"} and set(sessions["road_surface"]) == {"unknown"}
    # anonymised clock: no start time invented; Unix times: the first fix's
    assert pd.isna(sessions.loc["north_5hz", "start_time_utc"])
    assert sessions.loc["east_1hz", "start_time_utc"] == pd.Timestamp(1_718_000_000, unit="s", tz="UTC")
    assert pd.isna(sessions.loc["gap-1", "start_time_utc"])
    for sid, g in ego.groupby("session_id"):
        assert np.allclose(np.diff(g["timestamp_s"]), 0.1), sid
        assert g["state_index"].tolist() == list(range(len(g)))
        assert abs(g["x"].iloc[0]) < 1e-9 and abs(g["y"].iloc[0]) < 1e-9  # tangent plane at the first state
        x, y = wgs84_to_local(g["lat"], g["lon"], g["lat"].iloc[0], g["lon"].iloc[0])
        assert np.allclose(x, g["x"], atol=1e-3) and np.allclose(y, g["y"], atol=1e-3)
        assert sessions.loc[sid, "duration_s"] == pytest.approx(g["timestamp_s"].iloc[-1])
    north = ego[ego["session_id"] == "north_5hz"]
    assert len(north) == 601 and np.allclose(north["speed_mps"], 12.0, atol=0.05)
    assert np.allclose(north["heading"], np.pi / 2, atol=1e-3)  # north, from motion
    east = ego[ego["session_id"] == "east_1hz"]
    assert len(east) == 1201 and np.allclose(east["heading"], 0.0, atol=1e-9)  # compass 90 deg = +x
    assert np.allclose(east["speed_mps"], 8.0)
    assert sessions.loc["north_5hz", "distance_m"] == pytest.approx(720.0, rel=1e-3)


def test_gnss_import_manifest_records_provenance_and_repairs(gnss_import: tuple[Path, Path]) -> None:
    _root, log_dir = gnss_import
    summary = manifest(log_dir)["summary"]
    assert summary["format"] == "gnss" and summary["settings"]["rate_hz"] == 10.0
    assert summary["dataset_version"] and summary["license"] and len(summary["source_fingerprint"]) >= 8
    assert summary["sessions"] == 4 and summary["units"] == 3
    assert summary["dropped_or_repaired"] == {
        "fixes_repeated_or_untimed": 1,
        "fixes_without_position": 1,
        "gaps_split": 1,
    }


def test_import_rerun_is_a_noop_and_a_changed_file_changes_the_key(
    gnss_source: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source = Path(shutil.copytree(gnss_source, tmp_path / "src"))
    args = [
        "import",
        "format=gnss",
        f"source={source}",
        f"paths.root={tmp_path / 'root'}",
        "importer.workers=1",
    ]
    assert run(monkeypatch, *args) == 0
    first = artifact(tmp_path / "root", "import")
    stamp = (first / "COMPLETE").stat().st_mtime_ns
    assert run(monkeypatch, *args) == 0
    assert (first / "COMPLETE").stat().st_mtime_ns == stamp
    df = pd.read_csv(source / "gap.csv")
    df.iloc[:20].to_csv(source / "gap.csv", index=False)
    assert run(monkeypatch, *args) == 0
    folders = [p for p in (tmp_path / "root" / "import").iterdir() if not p.name.startswith(".")]
    assert len(folders) == 2
    # a setting of the format changes the key too
    assert run(monkeypatch, *args, "format.max_gap_s=60") == 0
    assert len([p for p in (tmp_path / "root" / "import").iterdir() if not p.name.startswith(".")]) == 3


def test_sharded_import_equals_the_whole_one(
    gnss_source: Path, gnss_import: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _root, whole = gnss_import
    args = ["import", "format=gnss", f"source={gnss_source}", f"paths.root={tmp_path}", "shards=2"]
    for i in range(2):
        assert run(monkeypatch, *args, f"shard={i}", "importer.workers=1") == 0
    assert run(monkeypatch, *args) == 0
    merged = artifact(tmp_path, "import")
    assert merged.name == whole.name  # same key: shards are not part of it
    for table in ("sessions.parquet", "ego_states.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(merged / table), pd.read_parquet(whole / table))


def test_bad_input_is_one_line_and_publishes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "bad"
    src.mkdir()
    pd.DataFrame({"time_s": [0.0, 1.0], "latitude": [LAT0, LAT0]}).to_csv(src / "trip.csv", index=False)
    root = tmp_path / "root"
    assert run(monkeypatch, "import", "format=gnss", f"source={src}", f"paths.root={root}") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trip.csv" in err[0] and "lon" in err[0] and "Traceback" not in err[0]
    assert not [p for p in (root / "import").iterdir() if not p.name.startswith(".lock")] or all(
        not (p / "COMPLETE").exists() for p in (root / "import").iterdir()
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(monkeypatch, "import", "format=gnss", f"source={empty}", f"paths.root={root}") == 1
    assert "no *.csv or *.parquet" in capsys.readouterr().err
    assert run(monkeypatch, "import", "format=gnss", f"paths.root={root}") == 1
    assert "source=" in capsys.readouterr().err
    assert run(monkeypatch, "import", "format=waymo", f"source={src}") == 2  # not a format (yet)
    err = capsys.readouterr().err
    assert "unknown format=waymo; choose one of: av2, commonroad, gnss, native" in err and "nuscenes" in err
    assert run(monkeypatch, "import", "format=gnss", f"source={src}", "format.time_base=gps") == 1
    assert "format.time_base" in capsys.readouterr().err
    pd.DataFrame({"time_s": [1.7e12, 1.7e12 + 1000], "lat": LAT0, "lon": LON0}).to_csv(
        src / "trip.csv", index=False
    )
    assert run(monkeypatch, "import", "format=gnss", f"source={src}", f"paths.root={root}") == 1
    assert "milli" in capsys.readouterr().err  # milliseconds are refused, not read as seconds


# ------------------------------------------------------------------------- resolution by later stages


def test_later_stages_resolve_the_import_from_format_and_source(gnss_source: Path, tmp_path: Path) -> None:
    from e2e_scale.stages import dag, registry
    from e2e_scale.study import compose

    args = ["format=gnss", f"source={gnss_source}", f"paths.root={tmp_path}"]
    cfg = compose(args, "label")
    with registry.batch():
        validate = registry.artifact_for("validate", cfg, args)
        imported = registry.artifact_for("import", cfg, args)
        assert set(validate.inputs) == {"import"} and validate.inputs["import"].key == imported.key
        label = registry.artifact_for("label", cfg, args)
    assert "format=gnss" in imported.build_command and f"source={gnss_source}" in imported.build_command
    steps = [s.name for s in dag.study_order() if s.enabled(cfg)]
    assert "generate" not in steps and steps.index("import") < steps.index("validate")
    assert label.key  # the chain resolves end to end
    # format=native (the default): source= is the log folder itself, no import step, validate keyed as before
    native = compose([f"source={gnss_source}", f"paths.root={tmp_path}"], "validate")
    with registry.batch():
        art = registry.artifact_for("validate", native, [])
    assert art.inputs == {} and not registry.get("import").enabled(native)


def test_format_native_imports_nothing(
    gnss_source: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert run(monkeypatch, "import", f"source={gnss_source}", f"paths.root={tmp_path}") == 0
    assert not (tmp_path / "import").exists()  # validate reads a native folder as it is


def test_validate_names_the_import_command_when_it_is_missing(
    gnss_source: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(monkeypatch, "validate", "format=gnss", f"source={gnss_source}", f"paths.root={tmp_path}") != 0
    err = capsys.readouterr().err
    assert f"e2e-scale import format=gnss source={gnss_source}" in err


@NEEDS_ISSUE14
def test_gnss_import_validate_split_label(
    gnss_import: tuple[Path, Path], gnss_source: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root, _log = gnss_import
    out = downstream(monkeypatch, root, ["format=gnss", f"source={gnss_source}"])
    verdicts = pd.read_parquet(out["validate"] / "sessions.parquet")
    assert (verdicts["status"] == "ok").all()
    assert manifest(out["split"])["summary"]["sessions"] == 4  # split needs only lat/lon


def _tree(root: Path, files: list[str]) -> None:
    for rel in files:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"x")


@pytest.mark.parametrize(
    ("fmt_path", "read", "camera", "never"),
    [
        (
            "e2e_scale.importers.nuscenes.NuScenesFormat",
            "v1.0-mini/scene.json",
            "samples/CAM_FRONT/a.jpg",
            "sweeps/LIDAR_TOP/a.pcd.bin",
        ),
        (
            "e2e_scale.importers.av2.Av2Format",
            "val/log1/city_SE3_egovehicle.feather",
            "val/log1/sensors/cameras/ring_front_left/1.jpg",
            "val/log1/sensors/lidar/1.feather",
        ),
        (  # a dataset folder named "sensors" above the logs is no log's sensors
            "e2e_scale.importers.av2.Av2Format",
            "sensors/val/log1/city_SE3_egovehicle.feather",
            "sensors/val/log1/sensors/cameras/ring_front_center/1.jpg",
            "sensors/val/log1/sensors/lidar/1.feather",
        ),
    ],
)
def test_source_fingerprint_covers_what_the_format_reads(
    tmp_path: Path, fmt_path: str, read: str, camera: str, never: str
) -> None:
    """A changed table changes the import's key; a changed image only with cameras on; a lidar sweep never."""
    import importlib

    from e2e_scale.importers.writer import fingerprint

    module, cls = fmt_path.rsplit(".", 1)
    fmt_class = getattr(importlib.import_module(module), cls)
    formats = {"cameras": fmt_class(cameras=True), "pose-only": fmt_class(cameras=False)}
    _tree(tmp_path, [read, camera, never])
    before = {k: fingerprint(tmp_path, f) for k, f in formats.items()}

    def changed(rel: str) -> dict:
        (tmp_path / rel).write_bytes(b"changed, longer")
        return {k: fingerprint(tmp_path, f) != before[k] for k, f in formats.items()}

    assert changed(never) == {"cameras": False, "pose-only": False}
    assert changed(camera) == {"cameras": True, "pose-only": False}
    assert changed(read) == {"cameras": True, "pose-only": True}
