"""Table structure: opening each table, its required columns and types, and reading rows with provenance."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads

from e2e_scale.logs.checks.defects import Defect, defect


def _type_fits(expected: pa.DataType, actual: pa.DataType) -> bool:
    """Loose: a converter may write int64 for int32 or float32 for float64, but never text for numbers."""
    if pa.types.is_dictionary(actual):
        actual = actual.value_type
    if pa.types.is_string(expected):
        return pa.types.is_string(actual) or pa.types.is_large_string(actual) or pa.types.is_null(actual)
    if pa.types.is_integer(expected):
        return pa.types.is_integer(actual)
    if pa.types.is_floating(expected):
        return pa.types.is_floating(actual) or pa.types.is_integer(actual)
    if pa.types.is_timestamp(expected):
        return pa.types.is_timestamp(actual)
    return actual == expected


def open_table(log_dir: Path, name: str) -> tuple[pads.Dataset | None, list[Defect]]:
    """The table as a dataset (a Parquet file or a folder of parts), or the defect saying why not."""
    path = Path(log_dir) / name
    if not path.exists():
        return None, [defect(name, "missing_table", f"{name} is missing; the contract requires it")]
    try:
        return pads.dataset(path, format="parquet", partitioning="hive"), []
    except (pa.ArrowException, OSError, ValueError) as err:
        return None, [defect(name, "unreadable_table", f"{name} cannot be read as Parquet: {err}")]


def check_columns(name: str, actual: pa.Schema, required: pa.Schema) -> list[Defect]:
    """Every required column of ``name`` is present with a type that can hold its values."""
    out = []
    for fld in required:
        if fld.name not in actual.names:
            out.append(
                defect(name, "missing_column", f"required column '{fld.name}' ({fld.type}) is missing")
            )
        elif not _type_fits(fld.type, actual.field(fld.name).type):
            out.append(
                defect(
                    name,
                    "wrong_column_type",
                    f"column '{fld.name}' is {actual.field(fld.name).type}, the contract says {fld.type}",
                )
            )
    return out


def usable_columns(actual: pa.Schema, required: pa.Schema, wanted: Iterable[str]) -> list[str]:
    """The ``wanted`` columns that are present with a type that fits: the ones the checks can read."""
    return [
        c for c in wanted if c in actual.names and _type_fits(required.field(c).type, actual.field(c).type)
    ]


def read_with_provenance(
    dataset: pads.Dataset, log_dir: Path, name: str, columns: Sequence[str], categorical: Sequence[str] = ()
) -> pd.DataFrame:
    """Read ``columns``; for a folder of parts add ``_file``/``_row`` (part file, 0-based row in it).

    ``categorical`` columns are dictionary-encoded before conversion: ids repeated over millions of
    states then cost a code each instead of a Python string each.
    """
    table = dataset.to_table(columns=list(columns))
    for c in categorical:
        if c in table.column_names and not pa.types.is_dictionary(table.schema.field(c).type):
            table = table.set_column(table.column_names.index(c), c, table.column(c).dictionary_encode())
    df = table.to_pandas()
    if (Path(log_dir) / name).is_file():
        return df  # where() defaults: the table's own name and the row position
    frags = list(dataset.get_fragments())
    counts = np.array([f.count_rows() for f in frags], dtype=np.int64)
    names = [os.path.relpath(f.path, log_dir) for f in frags]
    codes = np.repeat(np.arange(len(frags)), counts)
    df["_file"] = pd.Categorical.from_codes(codes, categories=pd.Index(names, dtype=object))
    df["_row"] = np.arange(len(df), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    return df


def read_session_rows(
    log_dir: Path,
    name: str,
    columns: Sequence[str],
    sessions: Iterable[str],
    orphans: bool,
    listed: Iterable[str],
    categorical: Sequence[str] = (),
    groups: dict[str, tuple[int, ...]] | None = None,
) -> pd.DataFrame:
    """The rows of ``sessions`` (and, with ``orphans``, of sessions not ``listed``) with ``_file``/``_row``.

    Streams the table batch by batch, so a part holds only its own rows; ``_file``/``_row`` are the rows'
    places in the whole table, so defects point at the same row whichever part found them. ``groups``
    (file relative to ``log_dir`` -> row groups, from :func:`e2e_scale.logs.io.row_groups`) reads only
    those row groups: a part's I/O is then its own rows, not the table, however many parts there are.
    """
    dataset = pads.dataset(Path(log_dir) / name, format="parquet", partitioning="hive")
    want = pa.array(sorted(set(sessions)), type=pa.string())
    known = pa.array(sorted(set(listed)), type=pa.string())
    tables, names, counts = [], [], []
    for frag in dataset.get_fragments():
        rel = name if (Path(log_dir) / name).is_file() else os.path.relpath(frag.path, log_dir)
        for piece, offset in _pieces(frag, None if groups is None else groups.get(rel, ())):
            for batch in piece.to_batches(schema=dataset.schema, columns=list(columns), use_threads=False):
                picked = _picked(batch, want, known, orphans)
                if len(picked):
                    tables.append(
                        pa.Table.from_batches([batch.take(picked)]).append_column(
                            "_row", pc.add(picked.cast(pa.int64()), offset)
                        )
                    )
                    names.append(rel)
                    counts.append(len(picked))
                offset += batch.num_rows
    if tables:
        table = pa.concat_tables(tables)
    else:
        fields = [dataset.schema.field(c) for c in columns]
        table = pa.schema([*fields, pa.field("_row", pa.int64())]).empty_table()
    return _with_file(table, categorical, names, counts, name)


def _pieces(frag: pads.ParquetFileFragment, wanted: tuple[int, ...] | None) -> list:
    """(fragment piece, its first row's position in the file): the whole file, or the row groups wanted."""
    if wanted is None:
        return [(frag, 0)]
    meta = frag.metadata
    starts = np.cumsum([0] + [meta.row_group(i).num_rows for i in range(meta.num_row_groups)])
    return [(frag.subset(row_group_ids=[rg]), int(starts[rg])) for rg in wanted]


def _picked(batch: pa.RecordBatch, want: pa.Array, known: pa.Array, orphans: bool) -> pa.Array:
    """Positions of the batch's rows of ``want`` (and, with ``orphans``, of ids not ``known``)."""
    sid = batch.column("session_id")
    if pa.types.is_dictionary(sid.type):
        sid = sid.cast(sid.type.value_type)
    mask = pc.is_in(sid.cast(pa.string()), value_set=want)
    if orphans:
        mask = pc.or_(mask, pc.invert(pc.is_in(sid.cast(pa.string()), value_set=known)))
    return pc.indices_nonzero(pc.fill_null(mask, False))


def _with_file(
    table: pa.Table, categorical: Sequence[str], names: list[str], counts: list[int], name: str
) -> pd.DataFrame:
    """The rows as a frame with ``_file`` (the part file of each row) before ``_row``."""
    for c in categorical:
        if c in table.column_names and not pa.types.is_dictionary(table.schema.field(c).type):
            table = table.set_column(
                table.column_names.index(c), c, table.column(c).combine_chunks().dictionary_encode()
            )
    df = table.to_pandas()
    files = pd.Index(list(dict.fromkeys(names)) or [name], dtype=object)
    codes = np.repeat(files.get_indexer(names), counts) if names else np.zeros(0, dtype=np.int64)
    df.insert(len(df.columns) - 1, "_file", pd.Categorical.from_codes(codes, categories=files))
    return df
