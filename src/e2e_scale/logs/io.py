"""Reading and writing log folders: one place that knows file names and map serialization."""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

log = logging.getLogger(__name__)

MAPS_DIR = "maps"
#: rows read at a time when a table is scanned in chunks of whole sessions: ~40 MB of ego states in
#: pandas (~7 h at 10 Hz), so a stage's peak memory does not grow with the hours of the log, and a
#: 10 h log is already read in chunks of this size
CHUNK_ROWS = 250_000
FRAMES_DIR = "frames"
GROUND_TRUTH_DIR = "ground_truth"
LANE_ATTRIBUTES_FILE = "lane_attributes.parquet"


def map_file(log_dir: Path, map_id: str) -> Path:
    """trajdata map ids are ``env:name``; ':' is not portable in file names, so it becomes '__'."""
    return Path(log_dir) / MAPS_DIR / f"{map_id.replace(':', '__')}.pb"


def frame_path(session_id: str, camera: str, state_index: int) -> str:
    """Path of a frame relative to the log folder."""
    return f"{FRAMES_DIR}/{session_id}/{camera}/{state_index:06d}.jpg"


def write_table(df: pd.DataFrame, path: Path, table_schema: pa.Schema) -> None:
    """Write ``df`` with the contract's column types first (extra columns follow as they are)."""
    extra = [c for c in df.columns if c not in table_schema.names]
    table = pa.Table.from_pandas(df[list(table_schema.names) + extra], preserve_index=False)
    fields = [
        table_schema.field(n) if n in table_schema.names else table.schema.field(n)
        for n in table.column_names
    ]
    table = table.cast(pa.schema(fields))
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_table(
    log_dir: Path, name: str, columns: list[str] | None = None, sessions: Collection[str] | None = None
) -> pd.DataFrame:
    """A table of a log folder (a Parquet file or a folder of parts) as a DataFrame; only the rows of
    ``sessions`` when given (filtered while scanning, so memory holds the selection, not the table)."""
    if sessions is None:
        return pd.read_parquet(Path(log_dir) / name, columns=columns)
    return pd.read_parquet(
        Path(log_dir) / name, columns=columns, filters=[("session_id", "in", list(sessions))]
    )


def table_files(log_dir: Path, name: str) -> list[Path]:
    """The Parquet file(s) of a table: the file itself, or a folder's parts in path order (as pandas and
    pyarrow datasets read them)."""
    path = Path(log_dir) / name
    return sorted(path.rglob("*.parquet")) if path.is_dir() else [path]


def scan_table(
    log_dir: Path, name: str, columns: list[str], batch_rows: int | None = None
) -> Iterator[pa.RecordBatch]:
    """A table's rows in file order, ``batch_rows`` (default :data:`CHUNK_ROWS`) at a time, reading only
    ``columns``."""
    for path in table_files(log_dir, name):
        # pre_buffer=False: a pre-buffering reader keeps every row group it read until the scan ends
        # (pyarrow 26), ~20-50 bytes per state: the memory would grow with the table after all
        pf = pq.ParquetFile(path, pre_buffer=False)
        yield from pf.iter_batches(batch_size=batch_rows or CHUNK_ROWS, columns=columns)


def sessions_contiguous(log_dir: Path, name: str) -> bool:
    """Whether every session's rows of a table are one run (as generate and the importers write them):
    what lets :func:`session_chunks` stream it. Reads only ``session_id``."""
    seen: set[str] = set()
    last = None
    for batch in scan_table(log_dir, name, ["session_id"]):
        ids = batch.column(0).to_numpy(zero_copy_only=False)
        if not len(ids):
            continue
        starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        runs = ids[starts].tolist()
        if runs[0] == last:
            runs = runs[1:]
        if len(set(runs)) != len(runs) or not seen.isdisjoint(runs):
            return False
        seen.update(runs)
        last = ids[-1]
    return True


def session_chunks(
    log_dir: Path,
    name: str,
    columns: list[str],
    sessions: Collection[str] | None = None,
    chunk_rows: int | None = None,
) -> Iterator[pd.DataFrame]:
    """A per-state table (with ``session_id``) as DataFrames of whole sessions, about ``chunk_rows`` rows
    (default :data:`CHUNK_ROWS`) each, in file order; only the rows of ``sessions`` when given. Memory
    stays at a chunk, not the table.

    A table whose sessions are not contiguous (rows of a session in two places) cannot be cut so; it is
    read whole and yielded as one chunk, with a warning, so the result is the same either way."""
    if "session_id" not in columns:
        raise ValueError("session_chunks needs the session_id column")
    keep = None if sessions is None else pa.array(list(sessions), pa.string())
    if not sessions_contiguous(log_dir, name):
        log.warning("%s: a session's rows are not contiguous; reading the table whole", Path(log_dir) / name)
        df = read_table(log_dir, name, columns=columns)
        yield df if keep is None else df[df["session_id"].isin(keep.to_pylist())].reset_index(drop=True)
        return
    carry: pa.Table | None = None
    for batch in scan_table(log_dir, name, columns, chunk_rows or CHUNK_ROWS):
        table = pa.Table.from_batches([batch])
        if keep is not None:
            ids = table.column("session_id")
            table = table.filter(pc.is_in(ids, value_set=keep.cast(ids.type)))
        if carry is not None:
            table = pa.concat_tables([carry, table])
        if not table.num_rows:
            continue
        ids = table.column("session_id").to_numpy()
        change = np.flatnonzero(ids[1:] != ids[:-1])
        if not len(change):  # one session so far: it may go on in the next batch
            carry = table
            continue
        cut = int(change[-1]) + 1  # the last session may go on in the next batch
        carry = table.slice(cut)
        yield table.slice(0, cut).to_pandas()
    if carry is not None and carry.num_rows:
        yield carry.to_pandas()


@dataclass(frozen=True)
class RowGroups:
    """Which Parquet row groups of a table hold each session's rows: what lets a task read its own sessions
    without scanning the table (generate writes a row group per session; any layout works)."""

    files: tuple[str, ...]  # the table's files, relative to the log folder, in read order
    groups: dict[str, tuple[tuple[int, int], ...]]  # session -> ((file index, row group), ...) in order
    others: tuple[tuple[int, int], ...] = ()  # row groups holding a row of no listed session (or null id)
    rows: dict[str, int] = field(default_factory=dict)  # session -> its rows in the table

    def chunks(self, sessions: Sequence[str], chunk_rows: int | None = None) -> list[list[str]]:
        """``sessions`` (in their order) cut into runs of about ``chunk_rows`` rows (default
        :data:`CHUNK_ROWS`) of this table, whole sessions each: what one chunk of work reads."""
        limit = chunk_rows or CHUNK_ROWS
        out: list[list[str]] = []
        size = limit
        for s in sessions:
            if size >= limit:
                out.append([])
                size = 0
            out[-1].append(s)
            size += self.rows.get(s, 0)
        return out

    def subset(self, sessions: Iterable[str]) -> RowGroups:
        """The index of ``sessions`` only: what one task carries."""
        keep = [s for s in sessions if s in self.groups]
        return RowGroups(self.files, {s: self.groups[s] for s in keep}, rows={s: self.rows[s] for s in keep})

    def of(self, sessions: Iterable[str], others: bool = False) -> dict[int, tuple[int, ...]]:
        """File index -> the row groups (ascending) that hold a row of ``sessions`` (and, with
        ``others``, of the sessions the index was not told of)."""
        picked = {g for s in sessions for g in self.groups.get(s, ())}
        if others:
            picked |= set(self.others)
        out: dict[int, list[int]] = {}
        for f, rg in sorted(picked):
            out.setdefault(f, []).append(rg)
        return {f: tuple(v) for f, v in out.items()}


def row_groups(log_dir: Path, name: str, listed: Collection[str] | None = None) -> RowGroups:
    """The :class:`RowGroups` of a per-session table, reading only ``session_id`` (one row group at a
    time); with ``listed``, the row groups holding other (or null) ids are ``others``."""
    files = table_files(log_dir, name)
    known = None if listed is None else set(listed)
    groups: dict[str, list[tuple[int, int]]] = {}
    rows: dict[str, int] = {}
    others: list[tuple[int, int]] = []
    for f, path in enumerate(files):
        pf = pq.ParquetFile(path)
        for rg in range(pf.num_row_groups):
            col = pf.read_row_group(rg, columns=["session_id"]).column(0)
            if pa.types.is_dictionary(col.type):
                col = col.cast(col.type.value_type)
            counts = pc.value_counts(col.cast(pa.string()))
            ids = counts.field("values").to_pylist()
            for s, n in zip(ids, counts.field("counts").to_pylist(), strict=True):
                if s is not None:
                    groups.setdefault(s, []).append((f, rg))
                    rows[s] = rows.get(s, 0) + n
            if any(s is None or (known is not None and s not in known) for s in ids):
                others.append((f, rg))
    rel = tuple(str(p.relative_to(log_dir)) if p != Path(log_dir) / name else name for p in files)
    return RowGroups(rel, {s: tuple(v) for s, v in groups.items()}, tuple(others), rows)


#: rows decoded at a time when row groups are read filtered: what one read holds before the filter
FILTER_BATCH_ROWS = 65_536


def session_mask(ids: pa.ChunkedArray | pa.Array, keep: pa.Array) -> pa.Array:
    """Which rows' ``session_id`` is in ``keep`` (a null id is not; a dictionary column is decoded)."""
    if pa.types.is_dictionary(ids.type):
        ids = ids.cast(ids.type.value_type)
    return pc.fill_null(pc.is_in(ids.cast(pa.string()), value_set=keep), False)


def filtered_batches(
    path: Path,
    groups: Sequence[int],
    columns: list[str] | None,
    keep: pa.Array | None,
    mask: Callable[[pa.Table], pa.Array] | None = None,
) -> list[pa.Table]:
    """The rows of row groups ``groups`` of one Parquet file whose ``session_id`` is in ``keep`` (all rows
    with None) and, with ``mask``, where ``mask(batch)`` holds, in file order, decoded
    :data:`FILTER_BATCH_ROWS` rows at a time and filtered at once: memory holds the selection plus one
    batch, not the row groups it came from (a row group may hold ~1 M rows of sessions nobody asked for)."""
    pf = pq.ParquetFile(path, pre_buffer=False)
    out = []
    for batch in pf.iter_batches(FILTER_BATCH_ROWS, row_groups=list(groups), columns=columns):
        table = pa.Table.from_batches([batch])
        rows = None if keep is None else session_mask(table.column("session_id"), keep)
        if mask is not None:
            extra = mask(table)
            rows = extra if rows is None else pc.and_(rows, extra)
        table = table if rows is None else table.filter(rows)
        if table.num_rows:
            out.append(table)
    return out


def read_sessions(
    log_dir: Path,
    name: str,
    columns: list[str],
    sessions: Collection[str],
    index: RowGroups | None = None,
) -> pd.DataFrame:
    """The rows of ``sessions`` in file order, reading only the row groups that hold them (``index``:
    :func:`row_groups`, built once by the caller): the same frame as :func:`read_table` with ``sessions``,
    at the memory and I/O of the selection, however many tasks read the table."""
    index = index or row_groups(log_dir, name)
    keep = pa.array(sorted(set(sessions)), pa.string())
    tables = []
    for f, groups in index.of(sessions).items():
        tables += filtered_batches(Path(log_dir) / index.files[f], groups, columns, keep)
    if not tables:
        schema = pq.ParquetFile(Path(log_dir) / index.files[0]).schema_arrow if index.files else None
        if schema is None:
            return pd.DataFrame(columns=columns)
        return schema.empty_table().select(columns).to_pandas()
    return pa.concat_tables(tables).to_pandas()


def save_vector_map(vec_map, path: Path) -> None:
    """Serialize a trajdata VectorMap the way trajdata caches maps (VectorizedMap protobuf, same bytes)."""
    from e2e_scale.logs.mapcodec import encode_vector_map

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_vector_map(vec_map))


def load_vector_map(path: Path):
    """Read a map written by :func:`save_vector_map` back into a trajdata VectorMap with lanes."""
    from e2e_scale.logs.mapcodec import decode_vector_map

    return decode_vector_map(Path(path).read_bytes(), incl_road_lanes=True)


def folder_fingerprint(source: Path, reads: Callable[[str], bool] | None = None) -> str:
    """Names, sizes and modification times of every file under ``source``: a changed file changes the key.

    One ``os.scandir`` listing and one stat per file, so a folder of 100,000 frame files costs seconds, not a
    read of every byte (validate keys a native log folder this way; an import keys the dataset it reads).
    ``reads(folder)`` False leaves a sub-folder out (relative, '/'-separated): one an import never reads.
    """
    import os

    from e2e_scale.store import content_key

    entries: list[tuple[str, int, int]] = []
    stack = [(Path(source), "")]
    while stack:
        folder, rel = stack.pop()
        with os.scandir(folder) as it:
            for entry in it:
                name = f"{rel}{entry.name}"
                if entry.is_dir(follow_symlinks=False):
                    if reads is None or reads(name):
                        stack.append((Path(entry.path), f"{name}/"))
                else:
                    st = entry.stat()
                    entries.append((name, st.st_size, st.st_mtime_ns))
    return content_key({"files": sorted(entries)})
