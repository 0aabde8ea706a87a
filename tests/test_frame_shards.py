"""Frames in tar shards (logs/framestore.py): writer and reader, generate and convert-frames both ways,
validate on a broken shard, and the same training inputs from either layout (docs/data-format.md)."""

from __future__ import annotations

import json
import pickle
import shutil
import tarfile
from io import BytesIO
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from e2e_scale.cli import main
from e2e_scale.logs import framestore, io, schema
from e2e_scale.stages import registry
from e2e_scale.study import compose

#: a one-region world of a few minutes: seconds to generate
WORLD = ["profile=test", "world.hours=0.08", "world.regions=1", "world.hub_regions=0", "camera.stride=50"]
SHARD_MB = "frames.shard_mb=0.02"  # 20 kB shards: several per session here


def _write_frames(writer, sessions=("a", "b"), states=(0, 5, 10, 15), cams=("front", "left")):
    rows, data = [], {}
    rng = np.random.default_rng(0)
    for s in sessions:
        for t in states:
            for c in cams:
                blob = rng.integers(0, 255, int(rng.integers(600, 3000)), dtype=np.uint8).tobytes()
                row = writer.write(s, c, t, blob)
                rows.append({"session_id": s, "state_index": t, "camera": c, **row})
                data[row["path"]] = blob
    return pd.DataFrame(rows), data


def test_shard_writer_keeps_samples_whole_renames_at_close_and_reads_back(tmp_path):
    w = framestore.frame_writer(tmp_path, layout="shards", shard_bytes=8_000)
    rows, data = _write_frames(w)
    frames_dir = tmp_path / io.FRAMES_DIR
    assert any(p.name.startswith(".") for p in frames_dir.iterdir())  # the open shard: a temporary name
    opened = set(rows["shard"])
    assert {f"{io.FRAMES_DIR}/{p.name}" for p in frames_dir.glob("*.tar")} < opened  # finished ones only
    w.close()
    assert {f"{io.FRAMES_DIR}/{p.name}" for p in frames_dir.iterdir()} == opened  # no temporary left
    assert len(opened) > 2
    # a sample (session, state) never spans two shards, and its cameras are adjacent members
    assert rows.groupby(["session_id", "state_index"])["shard"].nunique().max() == 1
    for shard, group in rows.groupby("shard"):
        with tarfile.open(tmp_path / shard) as tar:
            names = tar.getnames()
        assert names == list(group["path"])
        keys = [n.split(".")[0] for n in names]
        assert all(keys[i] == keys[i + 1] for i in range(0, len(keys), 2))  # front, left of one state
    assert rows["path"].iloc[1] == "a/000000.left.jpg"
    io.write_table(rows, tmp_path / schema.FRAMES_FILE, schema.FRAMES)
    reader = framestore.open_frames(tmp_path)
    assert isinstance(reader, framestore.ShardFrames)
    assert all(reader.read(p) == blob for p, blob in data.items())
    again = pickle.loads(pickle.dumps(reader))  # a DataLoader worker's copy opens its own files
    assert again._fds == {} and again.read("b/000015.front.jpg") == data["b/000015.front.jpg"]


def test_shard_writer_refuses_a_sample_written_apart_and_files_stay_the_default(tmp_path):
    w = framestore.frame_writer(tmp_path, layout="shards")
    w.write("a", "front", 0, b"x")
    w.write("a", "front", 1, b"y")
    with pytest.raises(ValueError, match="came apart"):
        w.write("a", "left", 0, b"z")
    w.close()
    files = tmp_path / "files"
    row = framestore.frame_writer(files).write("a", "front", 3, b"jpg")
    assert row == {"path": "frames/a/front/000003.jpg"}
    pd.DataFrame([{"session_id": "a", "state_index": 3, "camera": "front", **row}]).to_parquet(
        files / schema.FRAMES_FILE
    )
    assert isinstance(framestore.open_frames(files), framestore.FileFrames)
    assert framestore.key_of("files", 1024) is None  # the default layout adds nothing to any key
    with pytest.raises(Exception, match=r"frames\.layout=zip"):
        framestore.check_layout("zip")


def test_webdataset_reads_the_shards_as_samples(tmp_path):
    wds = pytest.importorskip("webdataset")
    w = framestore.frame_writer(tmp_path, layout="shards", shard_bytes=8_000)
    rows, data = _write_frames(w)
    w.close()
    framestore.write_shard_index(tmp_path, rows)
    index = json.loads((tmp_path / io.FRAMES_DIR / framestore.SHARD_INDEX).read_text())
    urls = [str(tmp_path / io.FRAMES_DIR / s["url"]) for s in index["shardlist"]]
    samples = list(wds.WebDataset(urls, shardshuffle=False))
    assert sum(s["nsamples"] for s in index["shardlist"]) == len(samples) == 8
    assert samples[0]["__key__"] == "a/000000" and samples[0]["left.jpg"] == data["a/000000.left.jpg"]


# --------------------------------------------------------------------------------------- with a world


def _artifact(cfg_args: list[str], stage: str) -> Path:
    registry.forget()
    return registry.artifact_for(stage, compose(cfg_args, stage)).path


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("shards")
    args = [*WORLD, f"paths.root={root}"]
    assert main(["generate", *args]) == 0
    assert main(["convert-frames", *args, "convert_frames.to=shards", SHARD_MB]) == 0
    return root, args


def _frames_bytes(log_dir: Path) -> dict[tuple, bytes]:
    table = pd.read_parquet(log_dir / schema.FRAMES_FILE)
    reader = framestore.open_frames(log_dir)
    keys = zip(table.session_id, table.state_index, table.camera, strict=True)
    return {k: reader.read(p) for k, p in zip(keys, table.path, strict=True)}


def test_convert_frames_round_trip_is_byte_identical(world):
    _root, args = world
    files = _artifact(args, "generate")
    shards = _artifact([*args, "convert_frames.to=shards", SHARD_MB], "convert-frames")
    assert framestore.layout_of(files) == "files" and framestore.layout_of(shards) == "shards"
    manifest = json.loads((shards / "manifest.json").read_text())["summary"]
    assert manifest["shards"] > 2 and manifest["frame_files"] == manifest["shards"] + 1  # + shardindex.json
    assert (shards / "ego_states.parquet").stat().st_ino == (files / "ego_states.parquet").stat().st_ino
    # and back: the sharded folder as a native source, converted to one file per frame
    back_args = [*args, f"source={shards}", "convert_frames.to=files"]
    assert main(["convert-frames", *back_args]) == 0
    back = _artifact(back_args, "convert-frames")
    original = _frames_bytes(files)
    assert _frames_bytes(shards) == original and _frames_bytes(back) == original
    a, b = pd.read_parquet(files / schema.FRAMES_FILE), pd.read_parquet(back / schema.FRAMES_FILE)
    pd.testing.assert_frame_equal(a, b)  # the same table, row for row, as generate wrote it


def test_generate_writes_shards_itself_with_the_same_frames_and_a_key_of_its_own(world):
    _root, args = world
    sharded = [*args, "frames=shards", SHARD_MB]
    assert main(["generate", *sharded]) == 0
    direct = _artifact(sharded, "generate")
    assert direct != _artifact(args, "generate") and framestore.layout_of(direct) == "shards"
    assert _frames_bytes(direct) == _frames_bytes(_artifact(args, "generate"))
    assert json.loads((direct / io.FRAMES_DIR / framestore.SHARD_INDEX).read_text())["shardlist"]
    # validate reads the converted folder when convert_frames.to is set: its own key, the same verdicts
    assert main(["validate", *args, "convert_frames.to=shards", SHARD_MB]) == 0
    registry.forget()
    cfg = compose([*args, "convert_frames.to=shards", SHARD_MB], "validate")
    validated = registry.read("validate", cfg)
    assert validated.source == _artifact([*args, "convert_frames.to=shards", SHARD_MB], "convert-frames")
    assert validated.usable and validated.summary["defects_by_check"] == {}


def test_validate_reports_a_broken_shard_by_shard_and_member(world, tmp_path):
    root, args = world
    shards = _artifact([*args, "convert_frames.to=shards", SHARD_MB], "convert-frames")
    broken = tmp_path / "broken"
    shutil.copytree(shards, broken)
    for name in ("manifest.json", "COMPLETE", "config.yaml"):
        (broken / name).unlink()
    table = pd.read_parquet(broken / schema.FRAMES_FILE)
    names = list(dict.fromkeys(table["shard"]))
    gone, lacking, corrupt, cut = names[0], names[1], names[2], names[3]
    (broken / gone).unlink()
    with tarfile.open(broken / lacking) as tar:  # rewritten without its first member
        kept = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    with tarfile.open(broken / lacking, "w") as tar:
        for m, blob in kept[1:]:
            tar.addfile(m, BytesIO(blob))
    row = table[table["shard"] == corrupt].iloc[0]
    with open(broken / corrupt, "r+b") as fh:  # same size, bytes that are no JPEG
        fh.seek(int(row["offset"]))
        fh.write(b"\0" * int(row["size"]))
    last = table[table["shard"] == cut].iloc[-1]
    with open(broken / cut, "r+b") as fh:
        fh.truncate(int(last["offset"]) + 10)
    table.loc[table.index[-1], "path"] = "elsewhere.jpg"  # not the member name readers look up
    table.to_parquet(broken / schema.FRAMES_FILE, index=False)
    assert main(["validate", *args, f"source={broken}"]) in (0, 1)  # 1: no session left usable
    (folder,) = (root / "validate").glob("broken-*")
    d = pd.read_parquet(folder / "defects.parquet")
    by = d.groupby("check")["message"].apply(list).to_dict()
    assert any(gone in m and "does not exist" in m for m in by["missing_shard"])
    first = kept[0][0].name
    assert any(f"{first} is not a member of shard {lacking}" in m for m in by["missing_frame"])
    assert any(m.startswith(f"{row['path']} in shard {corrupt}") for m in by["undecodable_frame"])
    assert any(f"{last['path']} runs past the end of shard {cut}" in m for m in by["undecodable_frame"])
    assert any("must be its member name" in m for m in by["bad_frame_path"])
    assert set(d["file"]) == {schema.FRAMES_FILE} and d["row"].notna().all()
    verdicts = pd.read_parquet(folder / "sessions.parquet").set_index("session_id")["status"]
    bad = set(table.loc[table["shard"].isin([gone, lacking, corrupt, cut]), "session_id"])
    bad.add(table["session_id"].iloc[-1])
    assert {s for s, v in verdicts.items() if v == "quarantined"} == bad


def test_training_frames_are_the_same_from_either_layout(world):
    from e2e_scale.training import frames as frame_io

    root, args = world
    files = _artifact(args, "generate")
    shards = _artifact([*args, "convert_frames.to=shards", SHARD_MB], "convert-frames")
    cams = ["front", "left", "right"]
    a_frames = pd.read_parquet(files / schema.FRAMES_FILE)
    b_frames = pd.read_parquet(shards / schema.FRAMES_FILE)
    keys = a_frames.drop_duplicates(["session_id", "state_index"])[["session_id", "state_index"]]
    a = frame_io.JpegFrames(files, frame_io.frame_paths(a_frames, keys, cams), (32, 12))
    b = pickle.loads(
        pickle.dumps(frame_io.JpegFrames(shards, frame_io.frame_paths(b_frames, keys, cams), (32, 12)))
    )
    assert len(a) == len(b) == len(keys) > 10
    assert all(np.array_equal(a[i], b[i]) for i in range(len(a)))
    out_a, out_b = root / "cache-a", root / "cache-b"
    out_a.mkdir(), out_b.mkdir()
    assert frame_io.build_cache(files, a_frames, cams, (32, 12), out_a, 2) == len(keys)
    frame_io.build_cache(shards, b_frames, cams, (32, 12), out_b, 2)
    assert np.array_equal(np.load(out_a / "frames.npy"), np.load(out_b / "frames.npy"))


@pytest.mark.slow
def test_sharded_world_trains_and_evaluates_to_the_same_metrics(tmp_path):
    """The test world (profile=test) through validate ... evaluate, frames as files and as shards."""
    run = [
        "dataset=0.0625h",
        "model.planner_width=64",
        "train.batch_size=8",
        "train.max_steps=4",
        "train.checkpoint_every=1000",
        "train.progress=false",
        "evaluate.figure_samples=2",
        "train.frame_cache=false",  # every batch decoded through the layout's reader
        # val/test on the log's own frames (not held-out-frames' dense ones): evaluate reads the layout too
        "held_out_frames.stride.val=null",
        "held_out_frames.stride.test=null",
    ]
    base = ["profile=test", f"paths.root={tmp_path}"]
    metrics = {}
    for layout, extra in (("files", []), ("shards", ["convert_frames.to=shards", "frames.shard_mb=0.05"])):
        args = [*base, *extra]
        stages = ["generate"] + (["convert-frames"] if extra else []) + ["validate", "split", "make-splits"]
        for stage in [*stages, "label"]:
            assert main([stage, *args]) == 0, (layout, stage)
        for stage in ("train", "evaluate"):
            assert main([stage, *args, *run]) == 0, (layout, stage)
        folder = _artifact([*args, *run], "evaluate")
        metrics[layout] = json.loads((folder / "metrics.json").read_text())["splits"]
    registry.forget()
    cfg = compose([*base, "convert_frames.to=shards", "frames.shard_mb=0.05", *run], "evaluate")
    assert framestore.layout_of(registry.read("validate", cfg).source) == "shards"
    assert metrics["files"]["test"]["all"]["n"] > 0
    assert metrics["shards"] == metrics["files"]


def test_av2_import_in_shards_by_two_jobs_has_the_files_imports_frames(tmp_path, monkeypatch):
    pytest.importorskip("av2", reason="format=av2 needs the av2 package: pip install -e '.[av2]'")
    from _av2_fixture import LOG_A, LOG_B, write_log
    from _import_helpers import artifact, run

    src = tmp_path / "sensor"
    write_log(src / "val", LOG_A, cameras=True)
    write_log(src / "val", LOG_B, cameras=True)
    base = ["import", "format=av2", f"source={src}", "importer.workers=1"]
    assert run(monkeypatch, *base, f"paths.root={tmp_path / 'files'}") == 0
    sharded = [*base, f"paths.root={tmp_path / 'shards'}", "frames=shards", SHARD_MB, "shards=2"]
    for i in range(2):  # two jobs, each task writing shards of its own
        assert run(monkeypatch, *sharded, f"shard={i}") == 0
    assert run(monkeypatch, *sharded) == 0
    files, shards = artifact(tmp_path / "files", "import"), artifact(tmp_path / "shards", "import")
    assert framestore.layout_of(shards) == "shards" and files.name != shards.name  # a key of its own
    table = pd.read_parquet(shards / schema.FRAMES_FILE)
    firsts = table.groupby("session_id")["shard"].first()  # each job's task opens a shard of its own
    assert len(firsts) == 2 and all(sh.startswith(f"frames/{s}-") for s, sh in firsts.items())
    assert not list((shards / io.FRAMES_DIR).glob(".*"))  # no temporary shard left
    assert _frames_bytes(shards) == _frames_bytes(files)


def test_shard_index_is_memory_mapped_shared_and_follows_the_table(tmp_path):
    """The index is cached as .npy files each process maps (one copy for a machine's processes): a
    pickled reader carries no index arrays, a second reader maps the same files, and a rewritten
    frames.parquet gets a new index."""
    w = framestore.frame_writer(tmp_path, layout="shards", shard_bytes=8_000)
    rows, data = _write_frames(w)
    w.close()
    io.write_table(rows, tmp_path / schema.FRAMES_FILE, schema.FRAMES)
    reader = framestore.open_frames(tmp_path)
    assert all(reader.read(p) == blob for p, blob in data.items())
    index = reader._index
    assert index.mapped and isinstance(index.keys, np.memmap)
    folder = framestore._ShardIndex.cache_folder(tmp_path)
    assert (folder / "keys.npy").is_file() and not list(folder.parent.glob(f".{folder.name}-*"))
    blob = pickle.dumps(reader)
    assert len(blob) < 2_000 and b"keys.npy" not in blob  # the arrays stay in the shared files
    other = pickle.loads(blob)
    assert other.read("b/000015.front.jpg") == data["b/000015.front.jpg"]
    assert Path(other._index.keys.filename) == folder / "keys.npy"
    io.write_table(rows.iloc[:4], tmp_path / schema.FRAMES_FILE, schema.FRAMES)  # a smaller table
    assert framestore._ShardIndex.cache_folder(tmp_path) != folder
    fresh = framestore.open_frames(tmp_path)
    assert fresh.read(rows["path"].iloc[0]) == data[rows["path"].iloc[0]]
    with pytest.raises(Exception, match="not in"):
        fresh.read(rows["path"].iloc[-1])
