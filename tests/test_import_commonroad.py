"""`format=commonroad`: a scenario written with commonroad-io's own writer, with the awkward parts real
maps have: a turn-only lanelet with a single successor, parallel lanelets without adjacency, an oncoming
neighbour link, a sidewalk, a successor outside the map (a crop), and a 25 Hz time step.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _commonroad_scenario import ORIGIN, SPEED, write_scenario
from _import_helpers import NEEDS_ISSUE14, artifact, assert_contract_schema, downstream, manifest, run
from e2e_scale.geo.frames import wgs84_to_local
from e2e_scale.logs import io

pytest.importorskip("commonroad", reason="format=commonroad needs commonroad-io (see docs/importers.md)")


@pytest.fixture(scope="module")
def scenario_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("commonroad") / "scenarios"
    write_scenario(folder / "USA_Fixture-1_1_T-1.xml")
    return folder


@pytest.fixture(scope="module")
def imported(scenario_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("root")
    mp = pytest.MonkeyPatch()
    try:
        args = [
            "import",
            "format=commonroad",
            f"source={scenario_dir}",
            f"paths.root={root}",
            "importer.workers=1",
        ]
        assert run(mp, *args) == 0
    finally:
        mp.undo()
    return root, artifact(root, "import")


def test_commonroad_lanelets_become_a_vector_map(imported: tuple[Path, Path]) -> None:
    _root, log_dir = imported
    assert_contract_schema(log_dir)
    maps = pd.read_parquet(log_dir / "maps.parquet")
    assert len(maps) == 1 and re.fullmatch(r"commonroad:USA_Fixture-1@[0-9a-f]{12}", maps["map_id"].iloc[0])
    assert (maps["origin_lat"].iloc[0], maps["origin_lon"].iloc[0]) == ORIGIN
    vm = io.load_vector_map(io.map_file(log_dir, maps["map_id"].iloc[0]))
    lanes = {lane.id: lane for lane in vm.lanes}
    assert set(lanes) == {"1", "2", "3", "4", "5", "6"}  # the sidewalk is left out
    assert lanes["1"].next_lanes == {"3", "5"} and lanes["3"].next_lanes == {"6"}
    assert lanes["6"].prev_lanes == {"3"}  # completed from 3's successor
    assert not lanes["1"].adj_lanes_left and not lanes["4"].adj_lanes_left  # oncoming: no lane change
    assert not lanes["1"].adj_lanes_right and not lanes["2"].adj_lanes_left  # parallel, unlinked: as given
    assert lanes["2"].next_lanes == {"99"}  # the crop's reference stays; the map reader drops it (#14)
    for lane in vm.lanes:
        steps = np.hypot(*np.diff(lane.center.points[:, :2], axis=0).T)
        assert steps.max() <= 1.0 + 1e-9
    summary = manifest(log_dir)["summary"]
    assert summary["dataset_version"] == "CommonRoad 2020a (handcrafted)"  # the root element's attributes
    stats = summary["dropped_or_repaired"]
    assert stats == {
        "lane_refs_outside_map": 1,
        "lanelets_not_for_vehicles": 1,
        "obstacles_not_vehicles": 1,
        "obstacles_too_short": 1,
        "oncoming_neighbours_dropped": 2,
        "predecessors_completed": 1,
    }


def test_commonroad_vehicles_become_pose_only_sessions(imported: tuple[Path, Path]) -> None:
    _root, log_dir = imported
    for absent in ("frames.parquet", "frames", "cameras.parquet"):
        assert not (log_dir / absent).exists()
    sessions = pd.read_parquet(log_dir / "sessions.parquet").set_index("session_id")
    assert sorted(sessions.index) == ["USA_Fixture-1_1_T-1-10", "USA_Fixture-1_1_T-1-11"]
    assert sessions["start_time_utc"].isna().all()  # CommonRoad states no date
    assert (sessions["map_id"] == pd.read_parquet(log_dir / "maps.parquet")["map_id"].iloc[0]).all()
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    assert 250 <= len(ego) <= 320 and set(ego["road_type"]) == {"urban"}  # the scenario's tag
    for _sid, g in ego.groupby("session_id"):
        assert np.allclose(np.diff(g["timestamp_s"]), 0.1)
        assert np.allclose(g["speed_mps"], SPEED)
        x, y = wgs84_to_local(g["lat"], g["lon"], *ORIGIN)
        assert np.allclose(x, g["x"], atol=1e-3) and np.allclose(y, g["y"], atol=1e-3)
    turn = ego[ego["session_id"].str.endswith("-10")]
    assert turn["heading"].iloc[0] == pytest.approx(0.0, abs=0.02)
    assert turn["heading"].iloc[-1] == pytest.approx(np.pi / 2, abs=0.02)  # left turn, then north


def test_commonroad_scenario_without_gps_needs_an_origin(
    scenario_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (scenario_dir / "USA_Fixture-1_1_T-1.xml").read_text()
    src = tmp_path / "nogps"
    src.mkdir()
    (src / "s.xml").write_text(text.replace(f"<gpsLatitude>{ORIGIN[0]}", "<gpsLatitude>999"))
    args = ["import", "format=commonroad", f"source={src}", f"paths.root={tmp_path}", "importer.workers=1"]
    assert run(monkeypatch, *args) == 1
    assert "format.origin_lat" in capsys.readouterr().err
    assert run(monkeypatch, *args, "format.origin_lat=34.0", "format.origin_lon=-118.0") == 0


@NEEDS_ISSUE14
def test_commonroad_import_validate_split_label(
    imported: tuple[Path, Path], scenario_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root, _log = imported
    out = downstream(monkeypatch, root, ["format=commonroad", f"source={scenario_dir}"])
    assert (pd.read_parquet(out["validate"] / "sessions.parquet")["status"] == "ok").all()
    assert manifest(out["label"])["summary"]  # the turn of session -10 is labelled from the map


def test_commonroad_files_of_one_network_share_one_map(
    scenario_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A recording cut into several files repeats its network: one map, written and counted once, whether
    the files are imported by one task or by several; a file whose network differs gets its own."""
    text = (scenario_dir / "USA_Fixture-1_1_T-1.xml").read_text()
    src = tmp_path / "recording"
    src.mkdir()
    for k in (1, 2, 3):
        (src / f"USA_Fixture-1_1_T-{k}.xml").write_text(text)
    moved = text.replace("<x>100.0</x>", "<x>100.5</x>", 1)  # one lanelet vertex elsewhere
    assert moved != text
    (src / "USA_Fixture-1_1_T-4.xml").write_text(moved)
    base = ["import", "format=commonroad", f"source={src}", "importer.workers=1"]
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'whole'}") == 0
    for i in range(3):  # three shards, each a task of its own
        assert run(monkeypatch, *base, f"paths.root={tmp_path / 'parts'}", "shards=3", f"shard={i}") == 0
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'parts'}", "shards=3") == 0
    logs = {tasks: artifact(tmp_path / name, "import") for tasks, name in ((1, "whole"), (3, "parts"))}
    for tasks, log_dir in logs.items():
        maps = pd.read_parquet(log_dir / "maps.parquet")
        sessions = pd.read_parquet(log_dir / "sessions.parquet").set_index("session_id")
        assert len(maps) == 2, tasks
        assert sorted(p.name for p in (log_dir / "maps").iterdir()) == sorted(
            io.map_file(log_dir, m).name for m in maps["map_id"]
        )
        by_file = sessions["map_id"].groupby(sessions.index.str.rsplit("-", n=1).str[0]).unique()
        assert by_file.map(len).eq(1).all()  # a file's sessions on one map
        first = by_file[[f"USA_Fixture-1_1_T-{k}" for k in (1, 2, 3)]].map(tuple)
        assert first.nunique() == 1 and first.iloc[0] != tuple(by_file["USA_Fixture-1_1_T-4"])
        stats = manifest(log_dir)["summary"]["dropped_or_repaired"]
        assert stats["oncoming_neighbours_dropped"] == 2 * 2  # once per map, not per file
        assert stats["obstacles_not_vehicles"] == 4  # once per file
    assert pd.read_parquet(logs[1] / "maps.parquet").equals(pd.read_parquet(logs[3] / "maps.parquet"))
    for pb in (logs[1] / "maps").iterdir():  # every shard that met a network wrote the same bytes
        assert pb.read_bytes() == (logs[3] / "maps" / pb.name).read_bytes()
