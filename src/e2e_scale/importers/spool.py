"""A task's ego states written a chunk at a time (so an import's memory does not grow with its
states): :class:`StateSpool` writes the sessions of a task into its part file under ``.ego-parts/``, and
:func:`write_ego_states` streams every task's part, in unit order, into ``ego_states.parquet``.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from e2e_scale.importers.base import Session
from e2e_scale.importers.tracks import Track
from e2e_scale.logs import io, schema

#: the tasks' ego-state part files, in the build folder until ``ego_states.parquet`` is written
EGO_PARTS = ".ego-parts"


def extent(track: Track) -> tuple[float, float]:
    """(duration [s], distance [m]) of a whole track, as sessions.parquet states them."""
    t = track
    duration_s = float(t.timestamp_s[-1] - t.timestamp_s[0]) if len(t) else 0.0
    return duration_s, float(np.hypot(np.diff(t.x), np.diff(t.y)).sum())


def _empty() -> pd.DataFrame:
    return pd.DataFrame({c: [] for c in schema.EGO_STATES.names})


def ego_table(sessions: list[Session], first: list[int] | None = None) -> pd.DataFrame:
    """ego_states.parquet's rows of the sessions (held whole), in order: one DataFrame for all of them (a
    DataFrame and three string columns per session cost more than the states of a short session).
    ``first``: each piece's first state index, where the sessions are chunks of longer ones (0 otherwise)."""
    if not sessions:
        return _empty()
    lengths = [len(s.track) for s in sessions]
    first = first or [0] * len(sessions)

    def per_state(values: list) -> np.ndarray:
        return np.repeat(np.array(values, dtype=object), lengths)

    def joined(get) -> np.ndarray:
        return np.concatenate([np.asarray(get(s)) for s in sessions])

    return pd.DataFrame(
        {
            "session_id": per_state([s.session_id for s in sessions]),
            "state_index": np.concatenate(
                [np.arange(a, a + n, dtype=np.int32) for a, n in zip(first, lengths, strict=True)]
            ),
            "timestamp_s": joined(lambda s: s.track.timestamp_s),
            "lat": joined(lambda s: s.lat),
            "lon": joined(lambda s: s.lon),
            "x": joined(lambda s: s.track.x),
            "y": joined(lambda s: s.track.y),
            "heading": joined(lambda s: s.track.heading),
            "speed_mps": joined(lambda s: s.track.speed_mps),
            "accel_mps2": joined(lambda s: s.track.accel_mps2),
            "jerk_mps3": joined(lambda s: s.track.jerk_mps3),
            "road_type": per_state([s.road_type for s in sessions]),
            "map_id": per_state([s.map_id for s in sessions]),
        }
    )


class _RowGroups:
    """A Parquet file of the ego states written in row groups of about ``rows`` rows: tables are buffered
    until they reach it (short sessions share a row group), then written."""

    def __init__(self, path: Path, rows: int) -> None:
        self.path, self.rows = path, max(1, rows)
        self.pending: list[pa.Table] = []
        self.buffered = 0
        self.writer: pq.ParquetWriter | None = None
        self.written = 0

    def add(self, table: pa.Table) -> None:
        self.pending.append(table)
        self.buffered += table.num_rows
        if self.buffered >= self.rows:
            self.flush()

    def flush(self) -> None:
        if not self.pending:
            return
        table = pa.concat_tables(self.pending) if len(self.pending) > 1 else self.pending[0]
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, table.schema)
        self.writer.write_table(table.cast(self.writer.schema), row_group_size=max(self.rows, table.num_rows))
        self.written += table.num_rows
        self.pending, self.buffered = [], 0

    def close(self) -> int:
        """Write what is buffered; the rows written."""
        self.flush()
        if self.writer is not None:
            self.writer.close()
        return self.written


def _arrow(df: pd.DataFrame) -> pa.Table:
    """ego states as Arrow with the contract's column types (as :func:`logs.io.write_table` writes them)."""
    return pa.Table.from_pandas(df, preserve_index=False).cast(
        pa.schema([schema.EGO_STATES.field(n) for n in schema.EGO_STATES.names]).with_metadata(
            pa.Table.from_pandas(df.iloc[:0], preserve_index=False).schema.metadata
        )
    )


class StateSpool:
    """A task's ego states into its part file, in session order, ``chunk_states`` states at a time: a lazy
    session's chunks are made and written one after another, short sessions share a chunk."""

    def __init__(self, path: Path, chunk_states: int) -> None:
        self.chunk = max(1, int(chunk_states))
        self.out = _RowGroups(path, self.chunk)
        self.pieces: list[Session] = []
        self.first: list[int] = []
        self.buffered = 0

    def add(self, s: Session) -> tuple[float, float]:
        """Spool the session's states; (duration [s], distance [m]) as :func:`extent` computes them from
        a whole track."""
        if s.lazy is None:
            self._piece(s, 0)
            return extent(s.track)
        steps = np.empty(max(0, s.lazy.n - 1))  # the distance is the sum of the same steps as one pass
        at, t0, t1, last = 0, 0.0, 0.0, None
        for track, lat, lon in s.states(self.chunk):
            if not len(track):
                continue
            if at == 0:
                t0 = float(track.timestamp_s[0])
            x, y = track.x, track.y
            if last is not None:
                x, y = np.r_[last[0], x], np.r_[last[1], y]
            d = np.hypot(np.diff(x), np.diff(y))
            start = at - 1 if last is not None else 0
            steps[start : start + len(d)] = d
            self._piece(replace(s, track=track, lat=lat, lon=lon, lazy=None, frames=[]), at)
            at += len(track)
            t1, last = float(track.timestamp_s[-1]), (track.x[-1:], track.y[-1:])
        if at != s.lazy.n:
            raise ValueError(f"session {s.session_id}: {at} states made, {s.lazy.n} announced")
        return (t1 - t0 if at else 0.0), float(steps.sum())

    def _piece(self, s: Session, first: int) -> None:
        self.pieces.append(s)
        self.first.append(first)
        self.buffered += len(s.track)
        if self.buffered >= self.chunk:
            self._flush()

    def _flush(self) -> None:
        if self.pieces:
            self.out.add(_arrow(ego_table(self.pieces, self.first)))
        self.pieces, self.first, self.buffered = [], [], 0

    def close(self) -> int:
        """Write what is buffered; the states written."""
        self._flush()
        return self.out.close()


def ego_part_name(first_unit: str) -> str:
    """A task's ego-state part file, relative to the output folder: named after its first unit (each unit
    is in one task), hashed so that any unit id makes a file name."""
    return f"{EGO_PARTS}/{hashlib.sha1(first_unit.encode()).hexdigest()[:20]}.parquet"


def write_ego_states(results: list, out: Path, chunk_rows: int = io.CHUNK_ROWS) -> int:
    """``ego_states.parquet`` from the tasks' part files (each result's ``ego_part``), streamed in unit
    order a row group at a time (then the parts removed); the states written."""
    target = _RowGroups(out / schema.EGO_STATES_FILE, chunk_rows)
    try:
        for r in results:
            if not r.ego_part:
                continue
            part = pq.ParquetFile(out / r.ego_part, pre_buffer=False)
            for i in range(part.num_row_groups):
                target.add(part.read_row_group(i))
    finally:
        written = target.close()
    if target.writer is None:  # no state at all: the empty table with the contract's columns
        io.write_table(_empty(), out / schema.EGO_STATES_FILE, schema.EGO_STATES)
    shutil.rmtree(out / EGO_PARTS, ignore_errors=True)
    return written
