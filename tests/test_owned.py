"""Shared machines: no cache entry or shard part another user could have written is ever read back.

One rule (``e2e_scale.owned.trusted``) for the frame-shard index cache, shard parts' ``results.pkl``,
trajdata's cache and the lane-graph cache (tests/test_labeling_stage.py): this user's own, writable by
nobody else, else ignored with a WARNING and built again. Making a file another user's own needs root;
those cases skip otherwise, and the group/other-writable ones run for everybody.
"""

from __future__ import annotations

import logging
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _import_helpers import artifact, run
from e2e_scale import owned
from e2e_scale.errors import MissingArtifactError
from e2e_scale.logs import framestore, io, schema

OTHER_UID = 54321  # a uid that is not this user's (chown to it needs root)
AS_ROOT = pytest.mark.skipif(
    not hasattr(os, "getuid") or os.getuid() != 0, reason="giving a file to another user needs root"
)


@pytest.fixture(autouse=True)
def private_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The system temp folder of these tests: their own, so no real cache is touched."""
    folder = tmp_path / "systemp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_trusted_is_own_and_not_writable_by_others(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    entry = tmp_path / "entry"
    entry.write_text("x")
    entry.chmod(0o644)
    assert owned.trusted("cache", entry)
    for mode in (0o664, 0o646):
        entry.chmod(mode)
        with caplog.at_level(logging.WARNING, logger="e2e_scale.owned"):
            assert not owned.trusted("cache", entry)
        assert "writable by group or others" in caplog.text and str(entry) in caplog.text
    entry.chmod(0o644)
    link = tmp_path / "link"
    link.symlink_to(entry)
    assert not owned.trusted("cache", link)  # the link is judged, not its target
    assert not owned.trusted("cache", tmp_path / "absent")


@AS_ROOT
def test_trusted_refuses_another_users_file(tmp_path: Path) -> None:
    entry = tmp_path / "entry"
    entry.write_text("x")
    entry.chmod(0o644)
    os.chown(entry, OTHER_UID, -1)
    assert owned.why_untrusted(entry) == f"owned by uid {OTHER_UID}, not this user ({os.getuid()})"
    assert not owned.trusted("cache", entry)


def test_user_temp_dir_is_per_user_and_private(private_temp: Path) -> None:
    folder = owned.user_temp_dir("shardindex")
    assert folder is not None and folder.parent == private_temp / f"e2e-scale-{os.getuid()}"
    assert folder.parent.stat().st_mode & 0o777 == 0o700
    folder.parent.chmod(0o777)  # opened to everybody after the fact: no cache at all
    assert owned.user_temp_dir("shardindex") is None


@AS_ROOT
def test_user_temp_dir_someone_else_made_first_is_not_used(private_temp: Path) -> None:
    planted = private_temp / f"e2e-scale-{os.getuid()}"
    planted.mkdir(mode=0o755)
    os.chown(planted, OTHER_UID, -1)
    assert owned.user_temp_dir("shardindex") is None


# ------------------------------------------------------------------------------- frame-shard index


def _sharded_log(folder: Path) -> dict[str, bytes]:
    w = framestore.frame_writer(folder, layout="shards", shard_bytes=8_000)
    rows, data = [], {}
    rng = np.random.default_rng(0)
    for s in ("a", "b"):
        for t in (0, 5, 10):
            blob = rng.integers(0, 255, 2000, dtype=np.uint8).tobytes()
            row = w.write(s, "front", t, blob)
            rows.append({"session_id": s, "state_index": t, "camera": "front", **row})
            data[row["path"]] = blob
    w.close()
    io.write_table(pd.DataFrame(rows), folder / schema.FRAMES_FILE, schema.FRAMES)
    return data


def _plant_index(folder: Path, like: Path) -> None:
    """An index cache at ``folder`` whose offsets point at the wrong bytes (all at offset 0)."""
    folder.mkdir(parents=True)
    for name in framestore._ShardIndex.ARRAYS:
        arr = np.load(like / f"{name}.npy")
        np.save(folder / f"{name}.npy", np.zeros_like(arr) if name == "offset" else arr)
    (folder / "names.json").write_text((like / "names.json").read_text())


@pytest.mark.parametrize("opened", ["file", "folder"])
def test_shard_index_cache_others_can_write_is_rebuilt(
    tmp_path: Path, private_temp: Path, opened: str, caplog: pytest.LogCaptureFixture
) -> None:
    log_dir = tmp_path / "log"
    data = _sharded_log(log_dir)
    first = framestore.open_frames(log_dir)
    assert all(first.read(p) == b for p, b in data.items())
    folder = framestore._ShardIndex.cache_folder(log_dir)
    assert folder is not None and folder.is_relative_to(private_temp / f"e2e-scale-{os.getuid()}")
    good = tmp_path / "good-index"
    os.rename(folder, good)
    _plant_index(folder, good)  # wrong offsets, opened to others below
    (folder / "offset.npy" if opened == "file" else folder).chmod(0o777)
    with caplog.at_level(logging.WARNING, logger="e2e_scale.owned"):
        fresh = framestore.open_frames(log_dir)
        assert all(fresh.read(p) == b for p, b in data.items())  # the planted offsets were not used
    assert "frame-shard index cache" in caplog.text and "ignoring it" in caplog.text
    assert owned.trusted("rebuilt index", folder, folder.iterdir())  # built again, private


@AS_ROOT
def test_shard_index_cache_of_another_user_is_never_read(tmp_path: Path) -> None:
    log_dir = tmp_path / "log"
    data = _sharded_log(log_dir)
    framestore.open_frames(log_dir).read(next(iter(data)))
    folder = framestore._ShardIndex.cache_folder(log_dir)
    good = tmp_path / "good-index"
    os.rename(folder, good)
    _plant_index(folder, good)
    for p in [folder, *folder.iterdir()]:
        os.chown(p, OTHER_UID, -1)
    fresh = framestore.open_frames(log_dir)
    assert all(fresh.read(p) == b for p, b in data.items())


# ------------------------------------------------------------------------------------- shard parts


def _trace(folder: Path) -> Path:
    folder.mkdir()
    t = np.arange(0, 30.0)
    for k in range(2):
        pd.DataFrame({"time_s": t, "lat": 52.5 + 1e-5 * t + 0.01 * k, "lon": 13.4}).to_csv(
            folder / f"trip{k}.csv", index=False
        )
    return folder


@pytest.mark.parametrize("as_other", [False, pytest.param(True, marks=AS_ROOT)])
def test_a_part_others_could_have_written_is_not_unpickled(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    as_other: bool,
    capsys: pytest.CaptureFixture[str],
) -> None:
    source = _trace(tmp_path / "traces")
    root = tmp_path / "root"
    args = [
        "import",
        "format=gnss",
        f"source={source}",
        f"paths.root={root}",
        "shards=2",
        "importer.workers=1",
    ]
    for i in range(2):
        assert run(monkeypatch, *args, f"shard={i}") == 0
    (results,) = (root / "import").glob(".parts-*/part-00001-of-00002/results.pkl")
    if as_other:
        os.chown(results, OTHER_UID, -1)
    else:
        results.chmod(0o666)
    loads: list = []
    real_load = pickle.load
    monkeypatch.setattr(pickle, "load", lambda fh: loads.append(fh.name) or real_load(fh))
    assert run(monkeypatch, *args) == 3  # that part counts as missing: exit 3, not built
    out = capsys.readouterr()
    assert "1 of 2 parts not finished (shard 1 " in out.err
    assert f"WARNING e2e_scale.owned: import part {results} is " in out.out  # the CLI logs to stdout
    assert str(results) not in loads
    assert run(monkeypatch, *args, "shard=1") == 0  # built again
    assert run(monkeypatch, *args) == 0
    assert artifact(root, "import")


def test_parts_results_refuses_an_untrusted_part_even_when_asked_directly(tmp_path: Path) -> None:
    from e2e_scale.stages._shards import Parts
    from e2e_scale.store import COMPLETE_MARKER

    class Art:
        stage = "import"
        path = tmp_path / "import" / "gnss-x-123"
        build_command = "e2e-scale import format=gnss"

    parts = Parts(Art(), 1)  # type: ignore[arg-type]
    part = parts.path(0)
    part.mkdir(parents=True)
    (part / "results.pkl").write_bytes(pickle.dumps([1]))
    (part / COMPLETE_MARKER).write_text("1\n")
    (part / "results.pkl").chmod(0o644)
    assert parts.results(0) == [1]
    (part / "results.pkl").chmod(0o646)
    with pytest.raises(MissingArtifactError, match="parts not finished"):
        parts.results(0)


# -------------------------------------------------------------------------------------- trajdata


def test_trajdata_cache_others_can_write_is_rebuilt(
    tmp_path_factory: pytest.TempPathFactory, private_temp: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("lanelet2", reason="trajdata's INTERACTION reader needs lanelet2")
    from _trajdata_fixture import ORIGIN, SHARED_MAP, write_interaction
    from e2e_scale.importers import trajdata as td

    if not SHARED_MAP.exists():
        pytest.skip(f"../shared is absent ({SHARED_MAP})")
    source = write_interaction(tmp_path_factory.mktemp("interaction-owned") / "DR", {"train": 1})
    fmt = td.TrajdataFormat(dataset="interaction_multi", origin_lat=ORIGIN[0], origin_lon=ORIGIN[1])
    cache = fmt._cache(source)
    assert cache.is_relative_to(private_temp / f"e2e-scale-{os.getuid()}")
    assert owned.trusted("trajdata cache", cache, cache.rglob("*"))
    scene = next(p for p in cache.rglob("*") if p.is_file() and p.name != td.SCENES_FILE)
    scene.chmod(0o666)
    with caplog.at_level(logging.WARNING, logger="e2e_scale.owned"):
        again = fmt._cache(source)
    assert again == cache and "trajdata cache" in caplog.text
    assert owned.trusted("trajdata cache", again, again.rglob("*"))  # built afresh
