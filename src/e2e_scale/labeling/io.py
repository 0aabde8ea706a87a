"""The label artifact's state table (``labels.parquet``): the contract between the labeler and training.

One row per labelled ego state: the states at ``label.state_rate_hz`` and every camera frame's state
(``frame`` true), so a frame row takes its state's label and a log without cameras still gets labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from e2e_scale.errors import UserError
from e2e_scale.labeling.params import ACTIONS

LABELS_FILE = "labels.parquet"
STATUSES = ("labelled", "unlabelled")

LABELS_SCHEMA = pa.schema(
    [
        ("session_id", pa.string()),
        ("state_index", pa.int32()),
        ("status", pa.string()),
        ("reason", pa.string()),
        ("action", pa.string()),
        ("action_distance_m", pa.float64()),
        ("action_angle_deg", pa.float64()),
        ("lane_sequence_id", pa.string()),
        ("match_score", pa.float64()),
        ("match_margin", pa.float64()),  # the best score less the best of a path saying otherwise
        ("reason_category", pa.string()),  # e2e_scale.labeling.reasons ("" where labelled)
        ("reason_value", pa.float64()),  # the figure behind the reason (its unit: reasons.TEXT)
    ]
)
LABEL_COLUMNS = list(LABELS_SCHEMA.names)  # what a reader may rely on
# written too: whether the state has a camera frame (a table without it has one row per frame: all true)
WRITTEN_SCHEMA = LABELS_SCHEMA.append(pa.field("frame", pa.bool_()))
#: rows per row group of labels.parquet (pyarrow's default for one write of a table)
ROW_GROUP_ROWS = 1024 * 1024


def labels_table(df: pd.DataFrame) -> pa.Table:
    """The contract's columns with their types (extra columns are not part of the contract)."""
    return pa.Table.from_pandas(df[WRITTEN_SCHEMA.names], preserve_index=False).cast(WRITTEN_SCHEMA)


def write_labels(df: pd.DataFrame, path: Path) -> None:
    """Write the contract's columns with their types in one table."""
    pq.write_table(labels_table(df), path, row_group_size=ROW_GROUP_ROWS)


def load_labels(
    path: Path | str, sessions: Sequence[str] | None = None, frames_only: bool = False
) -> pd.DataFrame:
    """``labels.parquet`` (or the label artifact folder holding it), checked against the contract; only
    the rows of ``sessions`` and (``frames_only``) of camera frames' states when given, filtered while
    reading (the table is sorted by session, so row groups of other sessions are skipped, and the others
    are decoded a batch at a time and filtered at once): what sample building needs, at the memory of
    its selection, not of the ~1 M-row groups it lies in."""
    path = Path(path)
    if path.is_dir():
        path = path / LABELS_FILE
    if not path.is_file():
        raise UserError(f"{path}: no label table; build it with `e2e-scale label`")
    df = _read_rows(path, None if sessions is None else sorted(set(sessions)), frames_only)
    missing = [c for c in LABEL_COLUMNS if c not in df.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing}; rebuild it with `e2e-scale label force=true`")
    bad_status = set(df["status"].unique()) - set(STATUSES)
    bad_action = set(df["action"].unique()) - set(ACTIONS)
    if bad_status or bad_action:
        raise UserError(f"{path}: unknown status {sorted(bad_status)} or action {sorted(bad_action)}")
    df["state_index"] = df["state_index"].astype(np.int32)
    if "frame" not in df.columns:
        df["frame"] = True
    return df


def _picked_groups(pf: pq.ParquetFile, sessions: list[str] | None) -> list[int]:
    """Row groups that may hold a row of ``sessions`` (sorted), from the ``session_id`` statistics (a
    group without them is read)."""
    import bisect

    if sessions is None:
        return list(range(pf.num_row_groups))
    col = pf.schema_arrow.get_field_index("session_id")
    picked = []
    for rg in range(pf.num_row_groups):
        stats = pf.metadata.row_group(rg).column(col).statistics
        if stats is None or not stats.has_min_max:
            picked.append(rg)
            continue
        i = bisect.bisect_left(sessions, stats.min)
        if i < len(sessions) and sessions[i] <= stats.max:
            picked.append(rg)
    return picked


def _read_rows(path: Path, sessions: list[str] | None, frames_only: bool) -> pd.DataFrame:
    """The rows of ``sessions`` (all with None), of frame states only with ``frames_only``."""
    from e2e_scale.logs.io import filtered_batches

    pf = pq.ParquetFile(path, pre_buffer=False)
    by_frame = frames_only and "frame" in pf.schema_arrow.names
    keep = None if sessions is None else pa.array(sessions, pa.string())
    tables = filtered_batches(
        path,
        _picked_groups(pf, sessions),
        None,
        keep,
        (lambda t: pc.fill_null(t.column("frame"), False)) if by_frame else None,
    )
    table = pa.concat_tables(tables) if tables else pf.schema_arrow.empty_table()
    return table.to_pandas()
