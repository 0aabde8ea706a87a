"""Defect records, the check codes, and the one helper that turns masks over a table into located defects.

Every check returns :class:`Defect` records (file, row, session, map, check code, message) instead of
raising, so one run reports every problem in a folder. Rows are 0-based positions in the named Parquet file
(or part file, for a table stored as a folder of parts: see ``tables.read_with_provenance``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.logs import schema

#: checks whose defects make the whole folder unusable
STRUCTURAL_CHECKS = frozenset(
    {
        "missing_table",
        "unreadable_table",
        "missing_column",
        "wrong_column_type",
        "bad_camera",
        "incomplete_cameras",
        "incomplete_maps",
    }
)

#: information, not defects: what a real log legitimately lacks or what was repaired where it was read;
#: they quarantine nothing and are reported apart from the defects
INFO_DESCRIPTIONS: dict[str, str] = {
    "pose_only": "no frames.parquet, frames/ or cameras.parquet: a pose-only log (train, evaluate and "
    "closed-loop need cameras)",
    "no_maps": "no maps.parquet or maps/: every session is map-less (x/y on a tangent plane at its first "
    "state)",
    "dropped_lane_refs": "references to lanes outside the map (a crop) dropped where the map is read",
}

#: one line per check code, for the report
CHECK_DESCRIPTIONS: dict[str, str] = {
    "missing_table": "a required table is missing",
    "unreadable_table": "a table is not readable Parquet",
    "missing_column": "a required column is missing",
    "wrong_column_type": "a required column has a type that cannot hold its values",
    "bad_camera": "camera with a non-positive image size or non-finite calibration",
    "incomplete_cameras": "frames.parquet, frames/ and cameras.parquet must be all present or all absent",
    "incomplete_maps": "maps/ without maps.parquet: maps.parquet and maps/ must be present together",
    "duplicate_session_id": "session_id appears more than once in sessions.parquet",
    "bad_session_id": "session_id is empty or contains '/'",
    "unknown_road_surface": f"road_surface not in {list(schema.ROAD_SURFACE_VALUES)}",
    "unknown_map": "refers to a map_id that maps.parquet does not list",
    "empty_session": "session without ego states",
    "unknown_session": "row refers to a session_id that sessions.parquet does not list",
    "bad_state_index": "state_index is not 0, 1, 2, ... within its session (duplicate or gap)",
    "nan_timestamp": "timestamp_s is NaN",
    "non_monotonic_timestamp": "timestamp_s is not strictly increasing within its session",
    "lat_out_of_range": "lat is NaN or outside [-90, 90]",
    "lon_out_of_range": "lon is NaN or outside [-180, 180]",
    "nan_xy": "x or y is NaN",
    "bad_speed": "speed_mps is NaN or negative",
    "jump_xy": "consecutive x/y further apart than max_speed_mps * dt + max_jump_slack_m",
    "jump_latlon": "consecutive lat/lon further apart than max_speed_mps * dt + max_jump_slack_m",
    "unknown_road_type": f"road_type not in {list(schema.ROAD_TYPE_VALUES)}",
    "nan_heading": "heading is NaN or infinite",
    "nan_accel": "accel_mps2 is NaN or infinite",
    "nan_jerk": "jerk_mps3 is NaN or infinite",
    "latlon_xy_mismatch": "lat/lon and x/y disagree by more than max_position_error_m (+ share x distance to "
    "the frame origin): lat/lon swapped, or x/y in another frame than the map",
    "off_nominal_rate": "measured state rate off nominal_rate_hz by more than rate_tolerance (resample)",
    "unknown_state_index": "frame refers to a state_index its session does not have",
    "unknown_camera": "frame refers to a camera that cameras.parquet does not list",
    "bad_frame_path": "frame path is empty, absolute or leaves the log folder",
    "missing_frame": "frame file does not exist (sharded layout: its member is not in its shard)",
    "missing_shard": "a frame shard that frames.parquet names does not exist (one record per session)",
    "unreadable_shard": "a frame shard is not a readable tar archive (one record per session)",
    "shard_index_mismatch": "frames.parquet's offset/size of a member differ from its shard's tar header",
    "undecodable_frame": "frame file (or shard member) is not a decodable image, or its shard is truncated",
    "frame_size_mismatch": "decoded frame size differs from cameras.parquet",
    "duplicate_map_id": "map_id appears more than once in maps.parquet",
    "bad_map_origin": "origin_lat/origin_lon NaN or out of range",
    "missing_map_file": "map file maps/<map_id>.pb does not exist",
    "unreadable_map": "map file is not a readable trajdata VectorMap",
    "no_lanes": "map has no lanes",
    "disconnected_successor": "a lane ends further than max_successor_gap_m from the start of its successor",
    "oncoming_neighbour": "a left/right neighbour runs against its lane (more than max_neighbour_angle_deg)",
}


@dataclass(frozen=True, slots=True)
class Defect:
    """One violation of the contract, located precisely enough to fix it by hand."""

    file: str
    row: int | None
    session_id: str | None
    map_id: str | None
    check: str
    message: str


def defects_frame(defects: Sequence[Defect]) -> pd.DataFrame:
    """Defects as a table (the ``defects.parquet`` of the validate artifact); row is nullable."""
    cols = {name: [getattr(d, name) for d in defects] for name in Defect.__dataclass_fields__}
    df = pd.DataFrame({k: pd.Series(v, dtype=object) for k, v in cols.items()})
    df["row"] = pd.array(cols["row"], dtype="Int64")
    return df


def defect(
    file: str, check: str, message: str, *, row: int | None = None, session_id: Any = None, map_id: Any = None
) -> Defect:
    """One defect that is not about a row of a table (a file, a map, a group of rows)."""
    return Defect(
        file=file,
        row=None if row is None else int(row),
        session_id=None if session_id is None or pd.isna(session_id) else str(session_id),
        map_id=None if map_id is None or pd.isna(map_id) else str(map_id),
        check=check,
        message=message,
    )


def where(df: pd.DataFrame, default_file: str) -> tuple[np.ndarray, np.ndarray]:
    """(file, row) of every row of a table read by ``read_with_provenance`` (or built by hand)."""
    n = len(df)
    files = df["_file"].astype(object).to_numpy() if "_file" in df else np.full(n, default_file, dtype=object)
    rows = df["_row"].to_numpy() if "_row" in df else np.arange(n)
    return files, rows


def fmt(v: float) -> str:
    """A number as a message shows it: NaN (and infinities) as 'NaN'."""
    return "NaN" if not np.isfinite(v) else f"{v:.6g}"


def strings(values: pd.Series, pos: np.ndarray) -> list[str | None]:
    """``values`` at positions ``pos`` as str or None, gathered in one step (not one .iat per row)."""
    picked = values.iloc[pos].astype(object)
    return [None if v is None or v is pd.NA or (isinstance(v, float) and v != v) else str(v) for v in picked]


class Rows:
    """Where the rows of a table came from, to turn masks over them into located defects.

    ``order`` maps the positions that masks index (e.g. ego states sorted by session and state) to the
    table's rows; None: masks index the rows themselves. Session and map ids stay as (categorical) Series
    and are looked up only for defective rows, so a clean folder with millions of states never materialises
    millions of Python strings.
    """

    def __init__(
        self,
        table: pd.DataFrame,
        default_file: str,
        session_id: pd.Series | None = None,
        map_id: pd.Series | None = None,
        order: np.ndarray | None = None,
    ) -> None:
        self.file, self.row = where(table, default_file)
        self.session_id = session_id
        self.map_id = map_id
        self.order = order

    def defects(self, mask: np.ndarray, check: str, message: Callable[[Any], str]) -> list[Defect]:
        """One ``check`` defect per True of ``mask``, with ``message(i)`` for mask position i."""
        at = np.flatnonzero(mask)
        return self.at(at, [check] * len(at), [message(i) for i in at])

    def at(self, at: np.ndarray, checks: Sequence[str], messages: Sequence[str]) -> list[Defect]:
        """One defect per position of ``at``, in that order, with its check code and message."""
        pos = at if self.order is None else self.order[at]
        if not len(pos):
            return []
        none = [None] * len(pos)
        sids = strings(self.session_id, pos) if self.session_id is not None else none
        mids = strings(self.map_id, pos) if self.map_id is not None else none
        return [
            Defect(str(f), r, s, m, c, msg)
            for f, r, s, m, c, msg in zip(
                self.file[pos], self.row[pos].tolist(), sids, mids, checks, messages, strict=True
            )
        ]


def grouped(
    rows: Rows, mask: np.ndarray, check: str, what: Callable[[int, int, int, np.ndarray], str]
) -> list[Defect]:
    """One ``check`` defect per (file, session) of the positions under ``mask``, at its first row.

    For defects that come in runs (a NaN column, a session in another frame): one record per session
    names the count and the row range, ``what(count, first_row, last_row, mask_positions)``, instead of
    one record per state.
    """
    at = np.flatnonzero(mask)
    if not len(at):
        return []
    pos = at if rows.order is None else rows.order[at]
    sid = (
        rows.session_id.iloc[pos].astype(object)
        if rows.session_id is not None
        else pd.Series([None] * len(at))
    )
    keys = pd.DataFrame({"f": rows.file[pos], "s": sid.fillna("").to_numpy()})
    out: list[Defect] = []
    for idx in keys.groupby(["f", "s"], sort=False).indices.values():
        r = rows.row[pos[idx]]
        first = int(idx[np.argmin(r)])
        (d,) = rows.at(at[[first]], [check], [what(len(idx), int(r.min()), int(r.max()), at[idx])])
        out.append(d)
    return out
