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
