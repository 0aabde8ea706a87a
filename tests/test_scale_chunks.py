"""Issue #16.1: the data stages read ego states in chunks of whole sessions, and the result does not depend
on where the chunks are cut: split's session assignment, cells and ladder equal those of one whole-table
read, bit for bit, for chunks smaller than a session, and for tables whose sessions are out of order."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from _log_fixtures import pose_log_folder
from e2e_scale.cli import main
from e2e_scale.logs import io

SPLIT_TABLES = (
    "sessions.parquet",
    "clusters.parquet",
    "cells.parquet",
    "odd_report.parquet",
    "excluded.parquet",
)


def _states(runs: list[tuple[str, int]]) -> pd.DataFrame:
    sid = np.concatenate([[s] * n for s, n in runs])
    idx = np.concatenate([np.arange(n) for _, n in runs])
    return pd.DataFrame(
        {"session_id": sid, "state_index": idx.astype(np.int32), "x": np.arange(len(sid), dtype=float)}
    )


def test_session_chunks_hold_whole_sessions_and_every_row(tmp_path):
    df = _states([("a", 7), ("b", 1), ("c", 12), ("d", 3), ("e", 5)])
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp_path / "t.parquet", row_group_size=4)
    assert io.sessions_contiguous(tmp_path, "t.parquet")
    chunks = list(io.session_chunks(tmp_path, "t.parquet", ["session_id", "state_index", "x"], chunk_rows=4))
    assert len(chunks) > 2
    seen = [set(c["session_id"]) for c in chunks]
    assert all(a.isdisjoint(b) for i, a in enumerate(seen) for b in seen[i + 1 :])  # no session cut
    pd.testing.assert_frame_equal(pd.concat(chunks, ignore_index=True), df)
    some = pd.concat(list(io.session_chunks(tmp_path, "t.parquet", ["session_id", "x"], {"b", "d"}, 4)))
    assert list(some["x"]) == list(df.loc[df["session_id"].isin(["b", "d"]), "x"])


def test_a_table_with_a_session_in_two_places_is_read_whole(tmp_path):
    df = _states([("a", 3), ("b", 3), ("a", 2)])
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp_path / "t.parquet", row_group_size=2)
    assert not io.sessions_contiguous(tmp_path, "t.parquet")
    chunks = list(io.session_chunks(tmp_path, "t.parquet", ["session_id", "x"], chunk_rows=2))
    assert len(chunks) == 1 and list(chunks[0]["x"]) == list(df["x"])


def _split_pass(folder: Path, sessions: pd.DataFrame):
    from omegaconf import OmegaConf

    from e2e_scale.geo import sessions as split_sessions

    stats = (
        pd.concat(
            [
                split_sessions.fix_stats(c)
                for c in io.session_chunks(folder, "ego_states.parquet", ["session_id", "lat", "lon"])
            ]
        )
        .groupby(level=0, sort=False)
        .sum()
    )
    s = OmegaConf.create({"resolution": 11, "max_gap_m": 5.0, "workers": 1, "map_stride": 7})
    from e2e_scale.geo import odd

    code = pd.Index(sessions["session_id"])
    chunks = io.session_chunks(folder, "ego_states.parquet", odd.EGO_COLUMNS, sessions=code)
    return split_sessions.session_pass(chunks, sessions, code, stats, s)


def _train_states(folder: Path, sessions: pd.DataFrame, per_state: bool):
    from e2e_scale.stages import make_splits

    return make_splits.train_states(folder, sessions, pd.Index(sessions["session_id"]), per_state)


@pytest.mark.parametrize("reverse", [False, True])
def test_split_and_ladder_inputs_do_not_depend_on_the_chunks(tmp_path, monkeypatch, reverse):
    """Fast: the session pass of split and the ladder's state arrays, one chunk against 61-row chunks
    (under every session's length), with the sessions in code order and reversed in the file."""
    sessions, _ = pose_log_folder(tmp_path, reverse)
    monkeypatch.setattr(io, "CHUNK_ROWS", 10**9)
    whole = _split_pass(tmp_path, sessions)
    lad = {p: _train_states(tmp_path, sessions, p) for p in (False, True)}
    monkeypatch.setattr(io, "CHUNK_ROWS", 61)
    cut = _split_pass(tmp_path, sessions)
    assert whole.nan_fixes.to_dict() == cut.nan_fixes.to_dict() == {4: 4}
    assert np.array_equal(whole.hours, cut.hours) and np.array_equal(whole.odd, cut.odd)
    assert np.array_equal(whole.incidences.session, cut.incidences.session)
    assert np.array_equal(whole.incidences.cell, cut.incidences.cell)
    assert whole.incidences.points == cut.incidences.points > 0
    pd.testing.assert_frame_equal(whole.map_fixes, cut.map_fixes, check_exact=True)
    for per_state in (False, True):
        a, b = lad[per_state], _train_states(tmp_path, sessions, per_state)
        assert np.array_equal(a.pool_odd_h, b.pool_odd_h) and len(a.state_index) == len(b.state_index)
        bounds = [np.r_[x.units.start, x.units.end - 1] if x.units is not None else None for x in (a, b)]
        assert np.array_equal(  # per-session units keep state_index at their ends only
            a.state_index[bounds[0] if bounds[0] is not None else np.arange(len(a.state_index))],
            b.state_index[bounds[0] if bounds[0] is not None else np.arange(len(b.state_index))],
        )
        if per_state:
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("sess", "weights", "codes"))
        elif not reverse:  # in code order: per-session units, no per-state arrays
            assert b.sess is None and len(b.units.hours) == len(sessions)
            assert all(
                np.array_equal(getattr(a.units, f), getattr(b.units, f)) for f in ("start", "end", "odd")
            )
    # the per-session units equal those cut from the per-state arrays
    from e2e_scale.geo import ladder, odd

    full = lad[True]
    ref = ladder.make_units(full.sess, full.weights, full.codes, None)
    if lad[False].units is not None:
        assert np.array_equal(ref.hours, lad[False].units.hours) and np.array_equal(
            ref.odd, lad[False].units.odd
        )
    assert np.array_equal(
        odd.odd_hours(np.zeros(len(full.sess), np.int64), 1, full.codes, full.weights)[0],
        lad[False].pool_odd_h,
    )


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict:
    """The test world through split and make-splits with the default chunks (one chunk here)."""
    root = tmp_path_factory.mktemp("scale")
    args = ["profile=test", f"paths.root={root}"]
    for stage in ("generate", "validate", "split", "make-splits"):
        assert main([stage, *args]) == 0, stage
    return {
        "root": root,
        "args": args,
        "split": _tables(root, "split"),
        "ladder": _tables(root, "make-splits"),
    }


def _tables(root: Path, stage: str, granularity: str = "cluster") -> dict[str, pd.DataFrame]:
    def of(folder: Path) -> str:
        return json.loads((folder / "manifest.json").read_text())["summary"].get("granularity", "cluster")

    (folder,) = [f for f in (root / stage).glob("test-*") if of(f) == granularity]
    names = SPLIT_TABLES if stage == "split" else ("ladder.parquet", "val.parquet", "test.parquet")
    out = {n: pd.read_parquet(folder / n) for n in names}
    out.update({f"rungs/{p.name}": pd.read_parquet(p) for p in sorted((folder / "rungs").glob("*.parquet"))})
    return out


def _assert_same(a: dict[str, pd.DataFrame], b: dict[str, pd.DataFrame]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_exact=True, obj=name)


@pytest.mark.slow
def test_split_and_ladder_do_not_depend_on_the_chunks(world, monkeypatch):
    segment = [*world["args"], "ladder.granularity=segment"]
    assert main(["make-splits", *segment]) == 0
    segments = _tables(world["root"], "make-splits", "segment")
    monkeypatch.setattr(io, "CHUNK_ROWS", 997)  # under one session's ~1,100 states: every cut case
    for stage in ("split", "make-splits"):
        assert main([stage, *world["args"], "force=true"]) == 0, stage
    _assert_same(world["split"], _tables(world["root"], "split"))
    _assert_same(world["ladder"], _tables(world["root"], "make-splits"))
    assert main(["make-splits", *segment, "force=true"]) == 0
    _assert_same(segments, _tables(world["root"], "make-splits", "segment"))


@pytest.mark.slow
def test_ladder_from_a_table_out_of_session_order_is_the_same(world, monkeypatch):
    """Sessions reversed in the file: make-splits keeps per-state arrays then, and gets the same rungs."""
    (gen,) = (world["root"] / "generate").glob("test-*")
    path = gen / "ego_states.parquet"
    original = path.read_bytes()
    ego = pq.read_table(path)
    ids = ego.column("session_id").to_numpy(zero_copy_only=False)
    order = np.concatenate([np.flatnonzero(ids == s) for s in pd.unique(ids)[::-1]])
    monkeypatch.setattr(io, "CHUNK_ROWS", 997)
    try:
        pq.write_table(ego.take(pa.array(order)), path)
        for stage in ("split", "make-splits"):
            assert main([stage, *world["args"], "force=true"]) == 0, stage
        _assert_same(world["split"], _tables(world["root"], "split"))
        _assert_same(world["ladder"], _tables(world["root"], "make-splits"))
    finally:
        path.write_bytes(original)


@pytest.mark.slow
def test_generate_in_small_tasks_writes_the_same_world(tmp_path, monkeypatch):
    """generate's tasks hold at most generate.TASK_HOURS and spill their ego states to part files: a
    world cut into ~3-minute tasks equals the one built in region-sized tasks."""
    from e2e_scale.stages import generate

    def tables(root: Path) -> dict[str, pd.DataFrame]:
        (folder,) = (root / "generate").glob("test-*")
        assert not (folder / generate.EGO_PARTS).exists()
        return {p.name: pd.read_parquet(p) for p in sorted(folder.glob("*.parquet"))}

    assert main(["generate", "profile=test", f"paths.root={tmp_path / 'a'}"]) == 0
    monkeypatch.setattr(generate, "TASK_HOURS", 0.05)
    assert main(["generate", "profile=test", f"paths.root={tmp_path / 'b'}"]) == 0
    _assert_same(tables(tmp_path / "a"), tables(tmp_path / "b"))


def test_read_table_of_some_sessions_is_the_filtered_table(tmp_path):
    """Sample building reads only a rung's sessions: the same rows, in the same order, as a filter after
    reading everything."""
    _, ego = pose_log_folder(tmp_path, reverse=True)
    some = ["s07", "s02", "s05"]
    got = io.read_table(tmp_path, "ego_states.parquet", sessions=some)
    want = ego[ego["session_id"].isin(some)].reset_index(drop=True)
    pd.testing.assert_frame_equal(got, want, check_exact=True, check_dtype=False)


def test_world_summary_from_chunks_is_the_whole_summary():
    """generate summarises its world in chunks of whole sessions (bounded memory): the same figures,
    action mix included, as the summary of the whole table."""
    from e2e_scale.world.summary import world_summary, world_summary_chunked

    rng = np.random.default_rng(0)
    runs = [(f"s{i}", n) for i, n in enumerate((40, 25, 60, 33))]
    ego = _states(runs).drop(columns="x")
    ego["timestamp_s"] = ego["state_index"] / 10.0
    ego["lat"], ego["lon"] = 48.0 + rng.normal(0, 0.01, len(ego)), 11.0 + rng.normal(0, 0.01, len(ego))
    ego["road_type"] = rng.choice(["urban", "motorway"], len(ego))
    sessions = pd.DataFrame(
        {
            "session_id": [s for s, _ in runs],
            "region": ["a", "a", "b", "b"],
            "country": ["x", "x", "y", "y"],
            "start_time_utc": pd.to_datetime(
                ["2024-06-01 12:00", "2024-06-01 20:40", "2024-01-05 03:00", None], utc=True
            ),
            "duration_s": [n / 10.0 for _, n in runs],
            "distance_m": [100.0, 50.0, 300.0, 80.0],
            "road_surface": ["dry", "wet", "snow", "dry"],
        }
    )
    maneuvers = pd.DataFrame(
        {
            "session_id": ["s0", "s1", "s2", "s2", "s3"],
            "kind": ["turn_left", "lane_change_left", "turn_right", "lane_change_right", "turn_left"],
            "start_state": [35, 2, 10, 50, 20],
            "at_fork": [True, False, True, False, False],
        }
    )
    whole = world_summary(sessions, ego, pd.DataFrame(index=range(7)), maneuvers, 10.0)
    chunks = [ego[ego["session_id"].isin(ids)] for ids in (["s0"], ["s1", "s2"], ["s3"])]
    chunked = world_summary_chunked(sessions, chunks, 7, maneuvers, 10.0)
    assert whole["action_mix"]["turn"] > 0 and whole["action_mix"]["lane_change"] > 0
    assert chunked == whole
