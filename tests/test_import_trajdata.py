"""`format=trajdata`: an INTERACTION (multi-agent) folder in the vendor's layout, read by trajdata.

The fixture is the layout trajdata's INTERACTION reader expects: ``maps/DR_<location>.osm`` (the Lanelet2
project's real Karlsruhe map from ../shared, re-projected with lanelet2's own writer to INTERACTION's
anonymised origin at 0°N 0°E, so the file is what INTERACTION ships: lat/lon that are a metric frame) and
``train/`` / ``val/`` CSVs of 4 s cases at 10 Hz (``case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,
vx,vy,psi_rad,length,width``) with anonymised clocks (every case starts at 100 ms). Each case has three
cars driving lanelet routes of the map, a car seen for 0.7 s (too short) and a pedestrian (not a vehicle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import NEEDS_ISSUE14, artifact, assert_contract_schema, downstream, manifest, run
from _trajdata_fixture import (
    ARGS,
    FRAMES,
    GEO,
    LOCATION,
    ORIGIN,
    SHARED_MAP,
    write_interaction,
)
from e2e_scale.geo.frames import wgs84_to_local
from e2e_scale.logs import io


@pytest.fixture(scope="module")
def interaction_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip(
        "lanelet2", reason="trajdata's INTERACTION reader needs lanelet2 (pip install -e '.[trajdata]')"
    )
    if not SHARED_MAP.exists():
        pytest.skip(f"../shared is absent ({SHARED_MAP}): the fixture's map is the shared Lanelet2 map")
    return write_interaction(tmp_path_factory.mktemp("interaction") / "INTERACTION-Dataset-DR-multi-v1_2")


@pytest.fixture(scope="module")
def imported(interaction_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("root")
    cache = tmp_path_factory.mktemp("trajdata-cache")
    mp = pytest.MonkeyPatch()
    try:
        args = [
            "import",
            *ARGS,
            *GEO,
            f"source={interaction_dir}",
            f"paths.root={root}",
            "importer.workers=1",
        ]
        assert run(mp, *args, f"format.cache_dir={cache}") == 0
    finally:
        mp.undo()
    return root, artifact(root, "import")


def test_trajdata_map_is_trajdatas_vector_map_tidied(
    imported: tuple[Path, Path], interaction_dir: Path
) -> None:
    _root, log_dir = imported
    assert_contract_schema(log_dir)
    maps = pd.read_parquet(log_dir / "maps.parquet")
    assert maps["map_id"].tolist() == [f"interaction_multi:{LOCATION}"]
    assert (maps["origin_lat"].iloc[0], maps["origin_lon"].iloc[0]) == ORIGIN
    assert maps["region"].iloc[0] == LOCATION  # no region set: trajdata's location name
    vm = io.load_vector_map(io.map_file(log_dir, maps["map_id"].iloc[0]))
    lanes = {lane.id: lane for lane in vm.lanes}
    assert len(lanes) == 371  # every lanelet of the shared map, as trajdata's reader caches them
    for lane in lanes.values():  # no successor starts away from its lane's end (two-way lanelets' reversal)
        for nxt in lane.next_lanes & lanes.keys():
            gap = np.hypot(*(lane.center.points[-1, :2] - lanes[nxt].center.points[0, :2]))
            assert gap <= 2.0, (lane.id, nxt, gap)
    stats = manifest(log_dir)["summary"]["dropped_or_repaired"]
    assert stats["links_to_reversed_lanes_dropped"] > 0
    assert stats["agents_pedestrian_not_imported"] == 4 and stats["agents_too_short"] == 4


def test_trajdata_vehicles_become_pose_only_sessions(
    imported: tuple[Path, Path], interaction_dir: Path
) -> None:
    _root, log_dir = imported
    summary = manifest(log_dir)["summary"]
    assert summary["format"] == "trajdata" and "cache_dir" not in summary["settings"]
    assert summary["dataset_version"].startswith("interaction_multi as trajdata 1.4")
    for absent in ("frames.parquet", "frames", "cameras.parquet"):
        assert not (log_dir / absent).exists()
    sessions = pd.read_parquet(log_dir / "sessions.parquet").set_index("session_id")
    assert len(sessions) == 12  # 4 cases x 3 cars; the 0.7 s car and the pedestrians are left out
    assert f"DR_{LOCATION}_train_0-0_1" in sessions.index and f"DR_{LOCATION}_val_0-0_3" in sessions.index
    assert sessions["start_time_utc"].isna().all()  # INTERACTION's clock is anonymised
    assert (sessions["map_id"] == f"interaction_multi:{LOCATION}").all()
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    assert len(ego) == 12 * FRAMES
    for sid, g in ego.groupby("session_id"):
        assert np.allclose(np.diff(g["timestamp_s"]), 0.1)
        scene, agent = sid.split("-")
        split, case = scene.split("_")[-2:]
        track = int(agent.split("_")[1])
        csv = pd.read_csv(interaction_dir / split / f"DR_{LOCATION}_{split}.csv")
        row = csv[(csv["case_id"] == int(case) + 1) & (csv["track_id"] == track)]
        assert np.allclose(g["x"], row["x"]) and np.allclose(
            g["y"], row["y"]
        )  # 10 Hz in, the same states out
        assert np.allclose(g["speed_mps"], np.hypot(row["vx"], row["vy"]))
        assert np.median(g["speed_mps"]) == pytest.approx(8.0 + track, abs=0.01)
        x, y = wgs84_to_local(g["lat"], g["lon"], *ORIGIN)
        assert np.allclose(x, g["x"], atol=1e-3) and np.allclose(y, g["y"], atol=1e-3)
        step = np.hypot(np.diff(g["x"]), np.diff(g["y"]))
        assert np.median(step) == pytest.approx((8.0 + track) * 0.1, abs=0.002)
        assert np.allclose(np.angle(np.exp(1j * (g["heading"].to_numpy() - row["psi_rad"].to_numpy()))), 0.0)


def test_trajdata_colon_spelling_is_the_same_import(
    imported: tuple[Path, Path], interaction_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root, log_dir = imported
    args = [
        "import",
        "format=trajdata:interaction_multi",
        *GEO,
        f"source={interaction_dir}",
        f"paths.root={root}",
    ]
    assert run(monkeypatch, *args) == 0  # a no-op: the same key as format=trajdata format.dataset=...
    assert artifact(root, "import") == log_dir


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (
            ["format.dataset=interaction_mult"],
            "choose one of: interaction_multi, interaction_single, eupeds_eth",
        ),
        (["format.origin_lat=null", "format.origin_lon=null"], "format.origin_lat="),
        (["format.agent_types=[CAR]"], "trajdata's types: UNKNOWN, VEHICLE, PEDESTRIAN"),
    ],
)
def test_trajdata_bad_settings_are_one_line(
    interaction_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    needle: str,
) -> None:
    args = [
        "import",
        *ARGS,
        *GEO,
        f"source={interaction_dir}",
        f"paths.root={tmp_path}",
        "importer.workers=1",
    ]
    assert run(monkeypatch, *args, *extra) == 1
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "import").exists() or not any((tmp_path / "import").iterdir())


def test_trajdata_wrong_layout_names_what_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("lanelet2")
    src = tmp_path / "not-interaction"
    (src / "maps").mkdir(parents=True)
    (src / "tracks.txt").write_text("0 1 2 3\n")
    args = [
        "import",
        *ARGS,
        *GEO,
        f"source={src}",
        f"paths.root={tmp_path}",
        f"format.cache_dir={tmp_path}/c",
    ]
    assert run(monkeypatch, *args) == 1
    err = capsys.readouterr().err.strip()
    assert "no **/*.csv under" in err and "train|val/DR_<location>_<split>.csv" in err
    assert len(err.splitlines()) == 1 and not list((tmp_path / "c").rglob("*.dill"))


def test_drop_reversed_links_keeps_real_successors() -> None:
    from e2e_scale.importers.maps import Lane
    from e2e_scale.importers.trajdata import drop_reversed_links

    def lane(i: str, pts: list[tuple[float, float]], nxt: set[str]) -> Lane:
        c = np.asarray(pts, float)
        offset = np.array([0.0, 1.75])
        return Lane(i, c, c + offset, c - offset, next=nxt)

    lanes = [
        lane("a", [(0, 0), (10, 0)], {"b", "c", "outside"}),
        lane("b", [(10, 0), (20, 0)], set()),  # starts where a ends: a real successor
        lane("c", [(14, 0.5), (10.2, 0.3)], set()),  # ends where a ends: drawn the other way
    ]
    assert drop_reversed_links(lanes) == 1
    assert lanes[0].next == {"b", "outside"}  # references outside the map stay (the reader drops them)


def test_agent_arrays_orders_by_agent_and_time() -> None:
    from e2e_scale.importers.trajdata import agent_arrays

    cols = {
        "agent_id": np.array(["b", "a", "b", "a"], dtype=object),
        "scene_ts": np.array([1, 1, 0, 0]),
        "x": np.array([3.0, 1.0, 2.0, 0.0]),
        "y": np.zeros(4),
        "vx": np.array([3.0, 4.0, 3.0, 4.0]),
        "vy": np.full(4, 4.0),
        "heading": np.full(4, 0.5),
    }
    got = agent_arrays(cols, {"a", "b", "missing"})
    assert set(got) == {"a", "b"}
    ts, x, _y, heading, speed = got["b"]
    assert ts.tolist() == [0, 1] and x.tolist() == [2.0, 3.0] and heading.tolist() == [0.5, 0.5]
    assert np.allclose(got["a"][4], [np.hypot(4, 4)] * 2) and np.allclose(speed, 5.0)


@NEEDS_ISSUE14
def test_trajdata_import_validate_split_label(
    imported: tuple[Path, Path], interaction_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root, _log = imported
    out = downstream(monkeypatch, root, [*ARGS, *GEO, f"source={interaction_dir}"])
    assert (pd.read_parquet(out["validate"] / "sessions.parquet")["status"] == "ok").all()
    assert manifest(out["label"])["summary"]


def test_cli_rewrites_the_colon_spelling() -> None:
    from e2e_scale.cli import format_aliases

    assert format_aliases(["format=trajdata:nusc_mini", "source=/d"]) == [
        "format=trajdata",
        "format.dataset=nusc_mini",
        "source=/d",
    ]
    untouched = ["format=av2", "format.dataset=x", "source=/a:b", "format=trajdata", "paths.root=/r:s"]
    assert format_aliases(untouched) == untouched


def test_fast_cache_reads_agree_with_trajdatas_own(imported: tuple[Path, Path], tmp_path_factory) -> None:
    """The scene states read from trajdata's cache file equal DataFrameCache's; the map decoded with the
    project's codec equals trajdata's MapAPI.get_map (the importer uses the faster reads)."""
    from trajdata.caching import EnvCache
    from trajdata.caching.df_cache import DataFrameCache
    from trajdata.maps.map_api import MapAPI

    from e2e_scale.importers.trajdata import RASTER_PX_PER_M, agent_arrays, scene_columns
    from e2e_scale.logs.mapcodec import decode_vector_map

    caches = [
        p.parent
        for p in Path(tmp_path_factory.getbasetemp()).glob("trajdata-cache*/**/e2e_scale_scenes.json")
    ]
    assert caches, "the imported fixture's trajdata cache"
    cache = caches[0]
    scene = EnvCache.load(next(cache.glob("interaction_multi/*_train_1/scene_metadata_dt0.10.dill")))
    df = DataFrameCache(cache, scene).scene_data_df.reset_index()
    slow = agent_arrays({c: df[c].to_numpy() for c in df.columns}, {a.name for a in scene.agents})
    fast = agent_arrays(scene_columns(cache, scene), {a.name for a in scene.agents})
    assert slow.keys() == fast.keys() and len(fast) == 5
    for name in fast:
        for a, b in zip(slow[name], fast[name], strict=True):
            assert np.array_equal(a, b)
    ours = decode_vector_map(
        DataFrameCache.get_map_paths(cache, "interaction_multi", LOCATION, RASTER_PX_PER_M)[1].read_bytes(),
        incl_road_lanes=True,
    )
    theirs = MapAPI(cache).get_map(f"interaction_multi:{LOCATION}")
    assert len(ours.lanes) == len(theirs.lanes) == 371
    for a, b in zip(
        sorted(ours.lanes, key=lambda x: x.id), sorted(theirs.lanes, key=lambda x: x.id), strict=True
    ):
        assert a.id == b.id and np.array_equal(a.center.points, b.center.points)
        assert np.array_equal(a.left_edge.points, b.left_edge.points)
        assert (a.next_lanes, a.prev_lanes, a.adj_lanes_left) == (
            b.next_lanes,
            b.prev_lanes,
            b.adj_lanes_left,
        )


def test_c_pickled_scene_caches_are_dills_bytes(imported: tuple[Path, Path], tmp_path_factory) -> None:
    """The cache's scene pickles, written by the C pickler while trajdata builds it, load with dill, and
    the C pickler writes the bytes dill writes (in one process: a scene's frozensets follow the process's
    string hashing); what the C pickler cannot take goes to dill; trajdata's module is restored."""
    import dill
    from trajdata.caching import EnvCache, env_cache

    from e2e_scale.importers.trajdata_compat import _CPickledDill, fast_scene_pickles

    files = sorted(Path(tmp_path_factory.getbasetemp()).glob("trajdata-cache*/**/scene_metadata_dt*.dill"))
    assert files, "the imported fixture's scene pickles"
    for f in files[:5]:
        scene = EnvCache.load(f)  # dill reads what the swap wrote
        assert _CPickledDill(dill).dumps(scene) == dill.dumps(scene)
        back = dill.loads(_CPickledDill(dill).dumps(scene))
        assert [(a.name, a.type, a.first_timestep, a.last_timestep) for a in back.agents] == [
            (a.name, a.type, a.first_timestep, a.last_timestep) for a in scene.agents
        ]
    local = lambda x: x + 1  # noqa: E731 (what only dill pickles)
    assert dill.loads(_CPickledDill(dill).dumps(local))(1) == 2
    with fast_scene_pickles():
        assert isinstance(env_cache.dill, _CPickledDill)
    assert env_cache.dill is dill


EUPEDS_DT = 0.4  # ETH/UCY's annotation rate: 2.5 Hz


def write_eupeds(folder: Path) -> Path:
    """ETH/UCY in trajdata's layout: the eight ``<scene>.txt`` files (tab-separated frame, track, x, y; a
    frame every 10 video frames), two pedestrians walking straight for 8 s in each scene's train part and
    two more in its val part (trajdata cuts each file at a fixed frame)."""
    from trajdata.dataset_specific.eth_ucy_peds.eupeds_dataset import TRAINVAL_FRAME_SPLITS

    from e2e_scale.importers.trajdata import EUPEDS_SCENES

    folder.mkdir(parents=True, exist_ok=True)
    steps = np.arange(21)  # 8 s at 2.5 Hz
    for k, scene in enumerate(EUPEDS_SCENES):
        rows = []
        walks = [(1, 0, 1.2, 0.3), (2, 0, 0.9, 2.0), (3, TRAINVAL_FRAME_SPLITS[scene], 1.0, -1.0)]
        walks.append((4, TRAINVAL_FRAME_SPLITS[scene] + 5, 1.1, 1.0))
        for track, start, speed, angle in walks:
            d = speed * EUPEDS_DT * steps
            x, y = 2.0 * track + d * np.cos(angle), k + d * np.sin(angle)
            rows += [(10 * (start + s + 7), track, xx, yy) for s, xx, yy in zip(steps, x, y, strict=True)]
        text = "\n".join(f"{f:.1f}\t{t:.1f}\t{x:.4f}\t{y:.4f}" for f, t, x, y in sorted(rows))
        (folder / f"{scene}.txt").write_text(text + "\n")
    return folder


def test_trajdata_eth_pedestrians_at_2_5_hz_are_resampled_to_10_hz(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = write_eupeds(tmp_path / "eth_ucy_peds")
    args = [
        "import",
        "format=trajdata:eupeds_eth",
        "format.parts=[train]",
        "format.agent_types=[PEDESTRIAN]",  # ETH/UCY has pedestrians only: no driving data
        "format.origin_lat=47.37",
        "format.origin_lon=8.54",
        f"format.cache_dir={tmp_path / 'cache'}",
        f"source={src}",
        f"paths.root={tmp_path / 'root'}",
        "importer.workers=1",
    ]
    assert run(monkeypatch, *args) == 0
    log_dir = artifact(tmp_path / "root", "import")
    assert not (log_dir / "maps.parquet").exists()  # ETH/UCY has no maps
    sessions = pd.read_parquet(log_dir / "sessions.parquet")
    assert sorted(sessions["session_id"]) == ["biwi_eth_train-1", "biwi_eth_train-2"]
    assert sessions["map_id"].isna().all() and (sessions["region"] == "zurich").all()
    ego = pd.read_parquet(log_dir / "ego_states.parquet")
    for sid, speed in (("biwi_eth_train-1", 1.2), ("biwi_eth_train-2", 0.9)):
        g = ego[ego["session_id"] == sid]
        assert len(g) == 81 and np.allclose(np.diff(g["timestamp_s"]), 0.1)  # 8 s: 21 fixes -> 81 states
        step = np.hypot(np.diff(g["x"]), np.diff(g["y"]))
        assert np.allclose(step, speed * 0.1, atol=1e-3)  # straight at constant speed, interpolated
