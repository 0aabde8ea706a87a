"""Checks of a log folder against the contract in docs/data-format.md.

Every check returns :class:`Defect` records (file, row, session, map, check code, message) instead of raising,
so one run reports every problem in a folder. What a defect costs follows from its record:

* a **structural** defect (:data:`STRUCTURAL_CHECKS`) makes the whole folder unusable;
* a defect with a ``session_id`` quarantines that session;
* a defect with only a ``map_id`` quarantines every session driven on that map;
* anything else (rows that refer to sessions the folder does not have) is reported and quarantines nothing.

Rows are 0-based positions in the named Parquet file. The ego-state checks are vectorised over sorted
NumPy arrays because real folders hold millions of states; frames are probed in a thread pool because
``cv2.imdecode`` and file reads release the GIL.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads

from e2e_scale.logs import io, schema

log = logging.getLogger(__name__)

EARTH_RADIUS_M = 6_371_008.8

SESSIONS_FILE = "sessions.parquet"
EGO_STATES_FILE = "ego_states.parquet"
FRAMES_FILE = "frames.parquet"
CAMERAS_FILE = "cameras.parquet"
MAPS_FILE = "maps.parquet"

#: checks whose defects make the whole folder unusable
STRUCTURAL_CHECKS = frozenset(
    {"missing_table", "unreadable_table", "missing_column", "wrong_column_type", "bad_camera"}
)

#: one line per check code, for the report
CHECK_DESCRIPTIONS: dict[str, str] = {
    "missing_table": "a required table is missing",
    "unreadable_table": "a table is not readable Parquet",
    "missing_column": "a required column is missing",
    "wrong_column_type": "a required column has a type that cannot hold its values",
    "bad_camera": "camera with a non-positive image size or non-finite calibration",
    "duplicate_session_id": "session_id appears more than once in sessions.parquet",
    "bad_session_id": "session_id is empty or contains '/'",
    "unknown_road_surface": f"road_surface not in {list(schema.ROAD_SURFACES)}",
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
    "unknown_road_type": f"road_type not in {list(schema.ROAD_TYPES)}",
    "unknown_state_index": "frame refers to a state_index its session does not have",
    "unknown_camera": "frame refers to a camera that cameras.parquet does not list",
    "bad_frame_path": "frame path is empty, absolute or leaves the log folder",
    "missing_frame": "frame file does not exist",
    "undecodable_frame": "frame file is not a decodable image",
    "frame_size_mismatch": "decoded frame size differs from cameras.parquet",
    "duplicate_map_id": "map_id appears more than once in maps.parquet",
    "bad_map_origin": "origin_lat/origin_lon NaN or out of range",
    "missing_map_file": "map file maps/<map_id>.pb does not exist",
    "unreadable_map": "map file is not a readable trajdata VectorMap",
    "no_lanes": "map has no lanes",
    "dangling_lane_ref": "a lane refers to a lane id the map does not have",
}

#: columns each check needs, by table; a missing one is reported once by the structure check
_EGO_COLUMNS = (
    "session_id",
    "state_index",
    "timestamp_s",
    "lat",
    "lon",
    "x",
    "y",
    "speed_mps",
    "road_type",
    "map_id",
)
_LANE_REFS = ("next_lanes", "prev_lanes", "adj_lanes_left", "adj_lanes_right")
_FRAME_BATCH = 256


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


def _defect(
    file: str, check: str, message: str, *, row: int | None = None, session_id: Any = None, map_id: Any = None
) -> Defect:
    return Defect(
        file=file,
        row=None if row is None else int(row),
        session_id=None if session_id is None or pd.isna(session_id) else str(session_id),
        map_id=None if map_id is None or pd.isna(map_id) else str(map_id),
        check=check,
        message=message,
    )


# --------------------------------------------------------------------------------------------- structure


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
        return None, [_defect(name, "missing_table", f"{name} is missing; the contract requires it")]
    try:
        return pads.dataset(path, format="parquet", partitioning="hive"), []
    except (pa.ArrowException, OSError, ValueError) as err:
        return None, [_defect(name, "unreadable_table", f"{name} cannot be read as Parquet: {err}")]


def check_columns(name: str, actual: pa.Schema, required: pa.Schema) -> list[Defect]:
    """Every required column of ``name`` is present with a type that can hold its values."""
    out = []
    for fld in required:
        if fld.name not in actual.names:
            out.append(
                _defect(name, "missing_column", f"required column '{fld.name}' ({fld.type}) is missing")
            )
        elif not _type_fits(fld.type, actual.field(fld.name).type):
            out.append(
                _defect(
                    name,
                    "wrong_column_type",
                    f"column '{fld.name}' is {actual.field(fld.name).type}, the contract says {fld.type}",
                )
            )
    return out


def _usable_columns(actual: pa.Schema, required: pa.Schema, wanted: Iterable[str]) -> list[str]:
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
        return df  # _where() defaults: the table's own name and the row position
    frags = list(dataset.get_fragments())
    counts = np.array([f.count_rows() for f in frags], dtype=np.int64)
    names = [os.path.relpath(f.path, log_dir) for f in frags]
    codes = np.repeat(np.arange(len(frags)), counts)
    df["_file"] = pd.Categorical.from_codes(codes, categories=pd.Index(names, dtype=object))
    df["_row"] = np.arange(len(df), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    return df


def _where(df: pd.DataFrame, default_file: str) -> tuple[np.ndarray, np.ndarray]:
    """(file, row) of every row of a table read by :func:`read_with_provenance` (or built by hand)."""
    n = len(df)
    files = df["_file"].astype(object).to_numpy() if "_file" in df else np.full(n, default_file, dtype=object)
    rows = df["_row"].to_numpy() if "_row" in df else np.arange(n)
    return files, rows


# ---------------------------------------------------------------------------------------------- sessions


def check_sessions(
    sessions: pd.DataFrame, map_ids: set[str] | None, file: str = SESSIONS_FILE
) -> list[Defect]:
    """Identity, ODD surface and map reference of every session row (``map_ids=None``: maps unknown)."""
    out: list[Defect] = []
    files, rows = _where(sessions, file)
    sid = sessions["session_id"].astype(object).reset_index(drop=True)
    mid = sessions["map_id"].astype(object).reset_index(drop=True) if "map_id" in sessions else None

    def add(mask: np.ndarray, check: str, message: Any) -> None:
        for i in np.flatnonzero(mask):
            out.append(
                _defect(
                    str(files[i]),
                    check,
                    message(i),
                    row=rows[i],
                    session_id=sid.iat[i] or None,
                    map_id=None if mid is None else mid.iat[i],
                )
            )

    add(
        sid.duplicated(keep=False).to_numpy() & sid.notna().to_numpy(),
        "duplicate_session_id",
        lambda i: f"session_id '{sid.iat[i]}' is listed more than once",
    )
    text = sid.fillna("").astype(str)
    add(
        sid.isna().to_numpy()
        | (text.str.len() == 0).to_numpy()
        | text.str.contains("/", regex=False).to_numpy(),
        "bad_session_id",
        lambda i: f"session_id {sid.iat[i]!r} is empty or contains '/'",
    )
    if "road_surface" in sessions:
        surf = sessions["road_surface"].astype(object).reset_index(drop=True)
        add(
            ~surf.isin(schema.ROAD_SURFACES).to_numpy(),
            "unknown_road_surface",
            lambda i: f"road_surface {surf.iat[i]!r} is not one of {list(schema.ROAD_SURFACES)}",
        )
    if mid is not None and map_ids is not None:
        add(
            ~mid.isin(list(map_ids)).to_numpy(),
            "unknown_map",
            lambda i: f"map_id {mid.iat[i]!r} is not in maps.parquet",
        )
    return out


# -------------------------------------------------------------------------------------------- ego states


def _haversine_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dlat, dlon = p2 - p1, np.radians(lon2 - lon1)
    a = np.sin(dlat / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlon / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def _fmt(v: float) -> str:
    return "NaN" if not np.isfinite(v) else f"{v:.6g}"


class _Rows:
    """Where each ego state came from, to turn masks over the sorted arrays into located defects.

    Session and map ids stay as (categorical) Series and are looked up only for defective rows, so a
    clean folder with millions of states never materialises millions of Python strings.
    """

    def __init__(self, ego: pd.DataFrame, order: np.ndarray) -> None:
        self.file, self.row = _where(ego, EGO_STATES_FILE)
        self.sid = ego["session_id"]
        self.mid = ego.get("map_id")
        self.order = order

    def defects(self, mask: np.ndarray, check: str, messages: Iterable[str]) -> list[Defect]:
        """One defect per True of ``mask`` (sorted order), with the next message for each."""
        pos = self.order[np.flatnonzero(mask)]
        if not len(pos):
            return []
        sids = _strings(self.sid, pos)
        mids = _strings(self.mid, pos) if self.mid is not None else [None] * len(pos)
        return [
            Defect(str(f), r, s, m, check, msg)
            for f, r, s, m, msg in zip(
                self.file[pos], self.row[pos].tolist(), sids, mids, messages, strict=True
            )
        ]


def _strings(values: pd.Series, pos: np.ndarray) -> list[str | None]:
    """``values`` at positions ``pos`` as str or None, gathered in one step (not one .iat per row)."""
    picked = values.iloc[pos].astype(object)
    return [None if v is None or v is pd.NA or (isinstance(v, float) and v != v) else str(v) for v in picked]


def _grouped(rows: _Rows, mask: np.ndarray, keys: dict[str, pd.Series]) -> Any:
    """The rows under ``mask`` (original order) grouped by (file, *keys), with their rows in ``r``."""
    frame = pd.DataFrame(
        {"f": pd.Series(rows.file[mask], dtype=object), "r": rows.row[mask]}
        | {k: v[mask].astype(object).fillna("<null>").to_numpy() for k, v in keys.items()}
    )
    return frame.groupby(["f", *keys], sort=True)


def check_ego_states(
    ego: pd.DataFrame,
    session_ids: Iterable[str],
    map_ids: set[str] | None,
    max_speed_mps: float,
    max_jump_slack_m: float,
) -> list[Defect]:
    """Per-session checks of the 10 Hz states: order, time, position, plausible motion, ODD road type.

    ``ego`` may carry ``_file``/``_row`` (see :func:`read_with_provenance`); missing optional columns skip
    their checks (the structure check reports them). States are ordered by ``state_index`` within each
    session before anything consecutive is compared, so the file's row order does not matter.
    """
    out: list[Defect] = []
    known = pd.Index(pd.unique(pd.Series(list(session_ids), dtype=object)))
    sid = ego["session_id"]
    codes, uniques = pd.factorize(sid, use_na_sentinel=True)
    present = pd.Index(pd.Series(uniques, dtype=object))
    for s in known.difference(present, sort=False):
        out.append(
            _defect(SESSIONS_FILE, "empty_session", f"session '{s}' has no rows in ego_states", session_id=s)
        )
    if ego.empty:
        return out

    # Rows of sessions the folder does not list: one defect per (file, session), naming the rows; the
    # per-state checks below skip them (they belong to no session that could be quarantined).
    unknown = ~sid.isin(known).to_numpy()
    keep = np.flatnonzero(~unknown)
    has_index = "state_index" in ego
    state_index = ego["state_index"].to_numpy(dtype=np.float64, na_value=np.nan) if has_index else None
    if has_index:
        order = keep[np.lexsort((state_index[keep], codes[keep]))]
    else:
        order = keep[np.argsort(codes[keep], kind="stable")]
    rows = _Rows(ego, order)
    if unknown.any():
        for (f, s), g in _grouped(rows, unknown, {"s": sid}):
            out.append(
                _defect(
                    str(f),
                    "unknown_session",
                    f"{len(g)} ego state(s) of session {s!r}, which sessions.parquet does not list "
                    f"(rows {g['r'].min()}..{g['r'].max()})",
                    row=int(g["r"].min()),
                    session_id=None if s == "<null>" else s,
                )
            )
    n = len(order)
    if n == 0:
        return out
    codes = codes[order]
    first = np.ones(n, dtype=bool)
    first[1:] = codes[1:] != codes[:-1]
    cont = ~first  # this row continues the session of the previous row

    def col(name: str) -> np.ndarray | None:
        if name not in ego:
            return None
        return ego[name].to_numpy(dtype=np.float64, na_value=np.nan)[order]

    if has_index:
        si = state_index[order]
        prev = np.roll(si, 1)
        mask = (first & (si != 0)) | (cont & (si != prev + 1))
        out += rows.defects(
            mask,
            "bad_state_index",
            (
                f"state_index {_fmt(si[i])} at the start of the session (expected 0)"
                if first[i]
                else f"state_index {_fmt(si[i])} follows {_fmt(prev[i])} (expected {_fmt(prev[i] + 1)})"
                for i in np.flatnonzero(mask)
            ),
        )

    ts = col("timestamp_s")
    t_prev = None
    if ts is not None:
        nan_t = ~np.isfinite(ts)
        out += rows.defects(
            nan_t, "nan_timestamp", (f"timestamp_s is {_fmt(ts[i])}" for i in np.flatnonzero(nan_t))
        )
        # compare with the last finite timestamp of the same session, so a NaN cannot hide a step back
        last = np.maximum.accumulate(np.where(~nan_t | first, np.arange(n), 0))
        t_prev = np.full(n, np.nan)
        t_prev[1:] = ts[last][:-1]
        t_prev[first] = np.nan
        with np.errstate(invalid="ignore"):
            back = cont & ~nan_t & np.isfinite(t_prev) & (ts <= t_prev)
        out += rows.defects(
            back,
            "non_monotonic_timestamp",
            (
                f"timestamp_s {_fmt(ts[i])} is not after the previous {_fmt(t_prev[i])}"
                for i in np.flatnonzero(back)
            ),
        )

    lat, lon = col("lat"), col("lon")
    lat_ok = lon_ok = None
    if lat is not None:
        with np.errstate(invalid="ignore"):
            lat_ok = np.isfinite(lat) & (lat >= -90.0) & (lat <= 90.0)
        out += rows.defects(
            ~lat_ok,
            "lat_out_of_range",
            (f"lat {_fmt(lat[i])} is not in [-90, 90]" for i in np.flatnonzero(~lat_ok)),
        )
    if lon is not None:
        with np.errstate(invalid="ignore"):
            lon_ok = np.isfinite(lon) & (lon >= -180.0) & (lon <= 180.0)
        out += rows.defects(
            ~lon_ok,
            "lon_out_of_range",
            (f"lon {_fmt(lon[i])} is not in [-180, 180]" for i in np.flatnonzero(~lon_ok)),
        )

    x, y = col("x"), col("y")
    if x is not None and y is not None:
        bad_xy = ~(np.isfinite(x) & np.isfinite(y))
        out += rows.defects(
            bad_xy, "nan_xy", (f"x={_fmt(x[i])}, y={_fmt(y[i])}" for i in np.flatnonzero(bad_xy))
        )

    speed = col("speed_mps")
    if speed is not None:
        with np.errstate(invalid="ignore"):
            bad_v = ~(np.isfinite(speed) & (speed >= 0.0))
        out += rows.defects(
            bad_v,
            "bad_speed",
            (f"speed_mps {_fmt(speed[i])} is NaN or negative" for i in np.flatnonzero(bad_v)),
        )

    if t_prev is not None:
        dt = np.clip(ts - t_prev, 0.0, None)
        limit = max_speed_mps * dt + max_jump_slack_m
        if x is not None and y is not None:
            dist = np.hypot(x - np.roll(x, 1), y - np.roll(y, 1))
            with np.errstate(invalid="ignore"):
                jump = cont & np.isfinite(dist) & np.isfinite(limit) & (dist > limit)
            out += rows.defects(
                jump,
                "jump_xy",
                (
                    f"moved {dist[i]:.1f} m in {dt[i]:.3g} s from the previous state (limit {limit[i]:.1f} m)"
                    for i in np.flatnonzero(jump)
                ),
            )
        if lat_ok is not None and lon_ok is not None:
            ok = lat_ok & lon_ok
            pair = cont & ok & np.roll(ok, 1)
            dist = np.full(n, np.nan)
            dist[pair] = _haversine_m(np.roll(lat, 1)[pair], np.roll(lon, 1)[pair], lat[pair], lon[pair])
            with np.errstate(invalid="ignore"):
                jump = pair & np.isfinite(limit) & (dist > limit)
            out += rows.defects(
                jump,
                "jump_latlon",
                (
                    f"moved {dist[i]:.1f} m (haversine) in {dt[i]:.3g} s from the previous state "
                    f"(limit {limit[i]:.1f} m)"
                    for i in np.flatnonzero(jump)
                ),
            )

    if "road_type" in ego:
        road_type = ego["road_type"]
        bad_rt = ~road_type.isin(schema.ROAD_TYPES).to_numpy()[order]
        allowed = list(schema.ROAD_TYPES)
        values = _strings(road_type, order[np.flatnonzero(bad_rt)])
        out += rows.defects(
            bad_rt, "unknown_road_type", (f"road_type {v!r} is not one of {allowed}" for v in values)
        )

    if rows.mid is not None and map_ids is not None:
        bad_m = ~rows.mid.isin(list(map_ids)).to_numpy() & ~unknown
        if bad_m.any():
            for (f, s, m), g in _grouped(rows, bad_m, {"s": sid, "m": rows.mid}):
                out.append(
                    _defect(
                        str(f),
                        "unknown_map",
                        f"{len(g)} ego state(s) refer to map_id {m!r}, which maps.parquet does not list "
                        f"(rows {g['r'].min()}..{g['r'].max()})",
                        row=int(g["r"].min()),
                        session_id=s,
                        map_id=None if m == "<null>" else m,
                    )
                )
    return out


# ------------------------------------------------------------------------------------------------ frames


def check_frame_index(
    frames: pd.DataFrame,
    session_ids: Iterable[str],
    state_keys: pd.DataFrame | None,
    cameras: Iterable[str] | None,
    file: str = FRAMES_FILE,
) -> list[Defect]:
    """Every frame row refers to a listed session, one of its states, and a listed camera.

    ``state_keys``: the (session_id, state_index) pairs of ego_states; None skips that check.
    """
    out: list[Defect] = []
    if frames.empty:
        return out
    files, rows = _where(frames, file)
    sid = frames["session_id"].astype(object)
    known = set(session_ids)
    unknown = ~sid.isin(list(known)).to_numpy()
    for i in np.flatnonzero(unknown):
        out.append(
            _defect(
                str(files[i]),
                "unknown_session",
                f"frame of session {sid.iat[i]!r}, which sessions.parquet does not list",
                row=rows[i],
                session_id=sid.iat[i],
            )
        )
    if state_keys is not None and "state_index" in frames:
        # (session, state) pairs as int64 keys over the ego table's session codes: no Python tuples
        ego_sid = pd.Categorical(state_keys["session_id"])
        ego_si = state_keys["state_index"].to_numpy(dtype=np.float64, na_value=np.nan)
        ok = (ego_sid.codes >= 0) & np.isfinite(ego_si)
        ego_key = (ego_sid.codes[ok].astype(np.int64) << 32) + ego_si[ok].astype(np.int64)
        fr_codes = pd.Categorical(sid, categories=ego_sid.categories).codes.astype(np.int64)
        fr_si = frames["state_index"].to_numpy(dtype=np.float64, na_value=np.nan)
        valid = (fr_codes >= 0) & np.isfinite(fr_si) & (np.abs(np.nan_to_num(fr_si)) < 2**31)
        fr_key = (fr_codes << 32) + np.where(valid, np.nan_to_num(fr_si), 0).astype(np.int64)
        hit = valid & np.isin(fr_key, ego_key)
        for i in np.flatnonzero(~hit & ~unknown):
            out.append(
                _defect(
                    str(files[i]),
                    "unknown_state_index",
                    f"frame refers to state_index {_fmt(fr_si[i])} that session '{sid.iat[i]}' does not have",
                    row=rows[i],
                    session_id=sid.iat[i],
                )
            )
    if cameras is not None and "camera" in frames:
        cam = frames["camera"].astype(object)
        bad = ~cam.isin(list(cameras)).to_numpy()
        for i in np.flatnonzero(bad):
            out.append(
                _defect(
                    str(files[i]),
                    "unknown_camera",
                    f"camera {cam.iat[i]!r} is not in cameras.parquet",
                    row=rows[i],
                    session_id=sid.iat[i],
                )
            )
    return out


def _probe_batch(
    root: str, rels: Sequence[str], decode: bool
) -> list[tuple[str, tuple[int, int] | None, str]]:
    """(status, (height, width) or None, detail) per file: 'ok', 'missing' or 'undecodable'."""
    import cv2

    res: list[tuple[str, tuple[int, int] | None, str]] = []
    for rel in rels:
        full = os.path.join(root, rel)
        if not decode:
            res.append(("ok", None, "") if os.path.isfile(full) else ("missing", None, ""))
            continue
        try:
            with open(full, "rb") as fh:
                data = fh.read()
        except FileNotFoundError:
            res.append(("missing", None, ""))
            continue
        except OSError as err:  # a folder, no permission, ...
            res.append(("undecodable", None, f"cannot be read: {err.strerror or err}"))
            continue
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        except cv2.error:
            img = None
        if img is None:
            res.append(("undecodable", None, f"{len(data)} bytes do not decode as an image"))
        else:
            res.append(("ok", (int(img.shape[0]), int(img.shape[1])), ""))
    return res


def _safe_rel(p: Any) -> bool:
    if not isinstance(p, str) or not p or os.path.isabs(p):
        return False
    return ".." not in Path(p).parts


def check_frame_files(
    frames: pd.DataFrame,
    log_dir: Path,
    decode: bool,
    camera_sizes: Mapping[str, tuple[int, int]] | None = None,
    workers: int | None = None,
    file: str = FRAMES_FILE,
) -> list[Defect]:
    """Every frame's JPEG exists and (``decode``) decodes, at the size of its camera.

    Files are read whole with plain reads and decoded from memory, in batches over a thread pool.
    ``camera_sizes``: camera -> (width, height); None skips the size check.
    """
    out: list[Defect] = []
    if frames.empty or "path" not in frames:
        return out
    files, rows = _where(frames, file)
    paths = frames["path"].astype(object).to_numpy()
    sid = frames["session_id"].astype(object).to_numpy()
    cams = frames["camera"].astype(object).to_numpy() if "camera" in frames else np.full(len(frames), None)
    safe = np.fromiter((_safe_rel(p) for p in paths), dtype=bool, count=len(paths))
    for i in np.flatnonzero(~safe):
        out.append(
            _defect(
                str(files[i]),
                "bad_frame_path",
                f"path {paths[i]!r} must be relative to the log folder and stay inside it",
                row=rows[i],
                session_id=sid[i],
            )
        )
    todo = np.flatnonzero(safe)
    root = str(log_dir)
    workers = workers or min(16, os.cpu_count() or 1)  # decoding is CPU-bound; more threads only contend
    batches = [todo[k : k + _FRAME_BATCH] for k in range(0, len(todo), _FRAME_BATCH)]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = pool.map(lambda b: _probe_batch(root, [paths[i] for i in b], decode), batches)
        for batch, res in zip(batches, results, strict=True):
            for i, (status, shape, detail) in zip(batch, res, strict=True):
                if status == "missing":
                    out.append(
                        _defect(
                            str(files[i]),
                            "missing_frame",
                            f"{paths[i]} does not exist",
                            row=rows[i],
                            session_id=sid[i],
                        )
                    )
                elif status == "undecodable":
                    out.append(
                        _defect(
                            str(files[i]),
                            "undecodable_frame",
                            f"{paths[i]}: {detail}",
                            row=rows[i],
                            session_id=sid[i],
                        )
                    )
                elif shape is not None and camera_sizes is not None and cams[i] in camera_sizes:
                    w, h = camera_sizes[cams[i]]
                    if shape != (h, w):
                        out.append(
                            _defect(
                                str(files[i]),
                                "frame_size_mismatch",
                                f"{paths[i]} is {shape[1]}x{shape[0]}, camera '{cams[i]}' is {w}x{h}",
                                row=rows[i],
                                session_id=sid[i],
                            )
                        )
    return out


def check_cameras(cameras: pd.DataFrame, file: str = CAMERAS_FILE) -> list[Defect]:
    """Image sizes positive and calibration finite: every frame of the folder depends on them."""
    out = []
    files, rows = _where(cameras, file)
    num = [c for c in schema.CAMERAS_TABLE.names if c != "camera" and c in cameras]
    values = {c: cameras[c].to_numpy(dtype=np.float64, na_value=np.nan) for c in num}
    for i in range(len(cameras)):
        bad = [c for c in num if not np.isfinite(values[c][i])]
        bad += [c for c in ("width", "height") if c in values and c not in bad and values[c][i] <= 0]
        if bad:
            out.append(
                _defect(
                    str(files[i]),
                    "bad_camera",
                    f"camera {cameras['camera'].iat[i]!r}: bad {', '.join(bad)}",
                    row=rows[i],
                )
            )
    return out


# -------------------------------------------------------------------------------------------------- maps


def check_map_table(maps: pd.DataFrame, file: str = MAPS_FILE) -> list[Defect]:
    """Unique map ids and a WGS84 origin for every map row."""
    out = []
    files, rows = _where(maps, file)
    mid = maps["map_id"].astype(object)
    for i in np.flatnonzero(mid.duplicated(keep=False).to_numpy()):
        out.append(
            _defect(
                str(files[i]),
                "duplicate_map_id",
                f"map_id {mid.iat[i]!r} is listed more than once",
                row=rows[i],
                map_id=mid.iat[i],
            )
        )
    if "origin_lat" in maps and "origin_lon" in maps:
        lat = maps["origin_lat"].to_numpy(dtype=np.float64, na_value=np.nan)
        lon = maps["origin_lon"].to_numpy(dtype=np.float64, na_value=np.nan)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
        for i in np.flatnonzero(~ok):
            out.append(
                _defect(
                    str(files[i]),
                    "bad_map_origin",
                    f"origin ({_fmt(lat[i])}, {_fmt(lon[i])}) is not a WGS84 position",
                    row=rows[i],
                    map_id=mid.iat[i],
                )
            )
    return out


@dataclass(frozen=True)
class LaneRefs:
    """A lane's id and the lane ids it refers to (what the dangling-reference check needs of a RoadLane)."""

    id: str
    next_lanes: frozenset[str] = field(default_factory=frozenset)
    prev_lanes: frozenset[str] = field(default_factory=frozenset)
    adj_lanes_left: frozenset[str] = field(default_factory=frozenset)
    adj_lanes_right: frozenset[str] = field(default_factory=frozenset)


def check_lanes(map_id: str, lanes: Sequence[Any], file: str) -> list[Defect]:
    """A map has lanes, and every next/prev/adjacent lane id a lane names is a lane of the map.

    ``lanes``: trajdata RoadLanes or :class:`LaneRefs` (anything with ``id`` and the four id sets).
    """
    if not lanes:
        return [_defect(file, "no_lanes", f"map '{map_id}' has no lanes", map_id=map_id)]
    ids = {lane.id for lane in lanes}
    out = []
    for lane in lanes:
        for attr in _LANE_REFS:
            for ref in sorted(set(getattr(lane, attr)) - ids):
                out.append(
                    _defect(
                        file,
                        "dangling_lane_ref",
                        f"lane '{lane.id}' {attr} names lane '{ref}', which is not in the map",
                        map_id=map_id,
                    )
                )
    return out


def check_map_file(log_dir: Path, map_id: str) -> list[Defect]:
    """The map file exists, reads back as a trajdata VectorMap, and its lanes are consistent."""
    path = io.map_file(log_dir, map_id)
    rel = os.path.relpath(path, log_dir)
    if not path.is_file():
        return [_defect(rel, "missing_map_file", f"map '{map_id}' has no file {rel}", map_id=map_id)]
    try:
        vec_map = io.load_vector_map(path)
    except Exception as err:
        return [
            _defect(
                rel,
                "unreadable_map",
                f"{rel} is not a trajdata VectorMap: {type(err).__name__}: {err}",
                map_id=map_id,
            )
        ]
    from trajdata.maps.vec_map_elements import MapElementType

    lanes = list(vec_map.elements.get(MapElementType.ROAD_LANE, {}).values())
    return check_lanes(map_id, lanes, rel)


# ------------------------------------------------------------------------------------------- quarantine


def quarantine(
    defects: Sequence[Defect],
    session_ids: Sequence[str],
    session_maps: Mapping[str, set[str]],
) -> pd.DataFrame:
    """session_id, status (``ok``/``quarantined``) and reason for every listed session, in table order.

    ``session_maps``: session -> the maps it refers to (sessions.map_id and its ego states' map_id).
    """
    per_session: dict[str, dict[str, int]] = {}
    per_map: dict[str, dict[str, int]] = {}
    known = set(session_ids)
    for d in defects:
        if d.check in STRUCTURAL_CHECKS:
            continue
        if d.session_id is not None:
            if d.session_id in known:
                bucket = per_session.setdefault(d.session_id, {})
                bucket[d.check] = bucket.get(d.check, 0) + 1
        elif d.map_id is not None:
            bucket = per_map.setdefault(d.map_id, {})
            bucket[d.check] = bucket.get(d.check, 0) + 1
    ids = list(dict.fromkeys(session_ids))
    status, reason = [], []
    for s in ids:
        parts = [f"{c} x{n}" for c, n in sorted(per_session.get(s, {}).items())]
        for m in sorted(session_maps.get(s, set())):
            if m in per_map:
                parts.append(f"map '{m}': " + ", ".join(f"{c} x{n}" for c, n in sorted(per_map[m].items())))
        status.append("quarantined" if parts else "ok")
        reason.append("; ".join(parts))
    return pd.DataFrame({"session_id": pd.Series(ids, dtype=object), "status": status, "reason": reason})


# ------------------------------------------------------------------------------------------- the folder


@dataclass
class FolderReport:
    """Everything validate found in one folder."""

    defects: list[Defect]
    sessions: pd.DataFrame  # session_id, status, reason

    @property
    def structural(self) -> list[Defect]:
        return [d for d in self.defects if d.check in STRUCTURAL_CHECKS]

    @property
    def usable_sessions(self) -> int:
        return int((self.sessions["status"] == "ok").sum())

    @property
    def usable(self) -> bool:
        """Usable: nothing structural is wrong and at least one session survived quarantine."""
        return not self.structural and self.usable_sessions > 0

    def counts_by_check(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for d in self.defects:
            counts[d.check] = counts.get(d.check, 0) + 1
        return dict(sorted(counts.items()))


@dataclass
class FolderScan:
    """The folder-wide pass of a check: schemas and the small tables (sessions, maps, cameras).

    Cheap, and the same in every job, so each job of a sharded validate can plan its part from it; the
    per-map and per-session checks (:func:`check_part`) do the expensive reading.
    """

    log_dir: Path
    head: list[Defect]  # table structure, sessions and map table defects (reported first)
    camera_defects: list[Defect]  # reported after the map files, as check_folder always did
    session_ids: list[str]  # listed sessions in table order (duplicates included)
    map_ids: set[str] | None  # None: maps.parquet unusable
    durations: dict[str, float]  # session -> duration_s where the table has it (cost estimates)
    session_maps: dict[str, set[str]]  # session -> map ids sessions.parquet gives it
    ego_columns: tuple[str, ...] | None  # usable ego columns; None: no ego checks
    frame_columns: tuple[str, ...] | None
    camera_names: tuple[str, ...] | None
    camera_sizes: dict[str, tuple[int, int]] | None  # camera -> (width, height)


@dataclass(frozen=True)
class PartTask:
    """One part of a folder check: some maps, some sessions and (in one part) the unlisted sessions."""

    log_dir: Path
    maps: tuple[str, ...]
    sessions: tuple[str, ...]
    orphans: bool  # also rows of sessions that sessions.parquet does not list
    listed: frozenset[str]
    map_ids: frozenset[str] | None
    ego_columns: tuple[str, ...] | None
    frame_columns: tuple[str, ...] | None
    camera_names: tuple[str, ...] | None
    camera_sizes: dict[str, tuple[int, int]] | None
    max_speed_mps: float
    max_jump_slack_m: float
    decode_frames: bool = True
    threads: int | None = None  # frame decoding threads; None: one per core (up to 16)


@dataclass
class PartReport:
    """What one part found, by the check family, for :func:`merge_parts`."""

    maps: list[Defect] = field(default_factory=list)
    ego: list[Defect] = field(default_factory=list)
    frame_index: list[Defect] = field(default_factory=list)
    frame_files: list[Defect] = field(default_factory=list)
    unreadable: dict[str, Defect] = field(default_factory=dict)  # table -> its read error
    session_maps: list[tuple[str, str]] = field(default_factory=list)  # (session, map) of ego states


_TABLE_KEYS = {
    SESSIONS_FILE: "session_id",
    EGO_STATES_FILE: "session_id",
    FRAMES_FILE: "session_id",
    CAMERAS_FILE: "camera",
    MAPS_FILE: "map_id",
}


def scan_folder(log_dir: Path) -> FolderScan:
    """Structure of every table, and the checks of sessions, maps and cameras tables (no ego, no frames)."""
    log_dir = Path(log_dir)
    head: list[Defect] = []
    small: dict[str, pd.DataFrame | None] = {SESSIONS_FILE: None, CAMERAS_FILE: None, MAPS_FILE: None}
    cols: dict[str, tuple[str, ...] | None] = {EGO_STATES_FILE: None, FRAMES_FILE: None}
    wanted = {
        SESSIONS_FILE: ("session_id", "map_id", "road_surface", "duration_s"),
        EGO_STATES_FILE: _EGO_COLUMNS,
        FRAMES_FILE: ("session_id", "state_index", "camera", "path"),
        CAMERAS_FILE: schema.CAMERAS_TABLE.names,
        MAPS_FILE: ("map_id", "origin_lat", "origin_lon"),
    }
    for name, required in schema.TABLES.items():
        dataset, errs = open_table(log_dir, name)
        head += errs
        if dataset is None:
            continue
        head += check_columns(name, dataset.schema, required)
        usable = _usable_columns(dataset.schema, required, wanted[name])
        if _TABLE_KEYS[name] not in usable:
            continue
        if name in cols:
            cols[name] = tuple(usable)
            continue
        try:
            small[name] = read_with_provenance(dataset, log_dir, name, usable)
        except (pa.ArrowException, OSError) as err:
            head.append(_defect(name, "unreadable_table", f"{name} cannot be read: {err}"))

    sessions, cameras, maps = small[SESSIONS_FILE], small[CAMERAS_FILE], small[MAPS_FILE]
    session_ids = list(sessions["session_id"].dropna().astype(str)) if sessions is not None else []
    map_ids = set(maps["map_id"].dropna().astype(str)) if maps is not None else None
    if sessions is not None:
        head += check_sessions(sessions, map_ids)
    if maps is not None:
        head += check_map_table(maps)
    camera_defects = check_cameras(cameras) if cameras is not None else []
    sizes = None
    if cameras is not None and {"width", "height"} <= set(cameras.columns):
        sizes = {
            str(c): (int(w), int(h))
            for c, w, h in zip(cameras["camera"], cameras["width"], cameras["height"], strict=True)
            if pd.notna(w) and pd.notna(h)
        }
    session_maps: dict[str, set[str]] = {}
    durations: dict[str, float] = {}
    if sessions is not None:
        if "map_id" in sessions:
            for s, m in zip(
                sessions["session_id"].astype(object), sessions["map_id"].astype(object), strict=True
            ):
                if pd.notna(s) and pd.notna(m):
                    session_maps.setdefault(str(s), set()).add(str(m))
        if "duration_s" in sessions:
            dur = pd.to_numeric(sessions["duration_s"], errors="coerce")
            durations = {
                str(s): float(d) for s, d in zip(sessions["session_id"], dur, strict=True) if pd.notna(s)
            }
    return FolderScan(
        log_dir=log_dir,
        head=head,
        camera_defects=camera_defects,
        session_ids=session_ids,
        map_ids=map_ids,
        durations=durations,
        session_maps=session_maps,
        ego_columns=cols[EGO_STATES_FILE],
        frame_columns=cols[FRAMES_FILE],
        camera_names=tuple(cameras["camera"].astype(str)) if cameras is not None else None,
        camera_sizes=sizes,
    )


def part_task(
    scan: FolderScan,
    maps: Sequence[str],
    sessions: Sequence[str],
    orphans: bool,
    max_speed_mps: float,
    max_jump_slack_m: float,
    decode_frames: bool = True,
    threads: int | None = None,
) -> PartTask:
    """The task that checks ``maps`` and ``sessions`` of a scanned folder."""
    return PartTask(
        log_dir=scan.log_dir,
        maps=tuple(maps),
        sessions=tuple(sessions),
        orphans=orphans,
        listed=frozenset(scan.session_ids),
        map_ids=None if scan.map_ids is None else frozenset(scan.map_ids),
        ego_columns=scan.ego_columns,
        frame_columns=scan.frame_columns,
        camera_names=scan.camera_names,
        camera_sizes=scan.camera_sizes,
        max_speed_mps=max_speed_mps,
        max_jump_slack_m=max_jump_slack_m,
        decode_frames=decode_frames,
        threads=threads,
    )


def read_session_rows(
    log_dir: Path,
    name: str,
    columns: Sequence[str],
    sessions: Iterable[str],
    orphans: bool,
    listed: Iterable[str],
    categorical: Sequence[str] = (),
) -> pd.DataFrame:
    """The rows of ``sessions`` (and, with ``orphans``, of sessions not ``listed``) with ``_file``/``_row``.

    Streams the table batch by batch, so a part holds only its own rows; ``_file``/``_row`` are the rows'
    places in the whole table, so defects point at the same row whichever part found them.
    """
    dataset = pads.dataset(Path(log_dir) / name, format="parquet", partitioning="hive")
    want = pa.array(sorted(set(sessions)), type=pa.string())
    known = pa.array(sorted(set(listed)), type=pa.string())
    tables, names, counts = [], [], []
    for frag in dataset.get_fragments():
        rel = name if (Path(log_dir) / name).is_file() else os.path.relpath(frag.path, log_dir)
        offset = 0
        for batch in frag.to_batches(schema=dataset.schema, columns=list(columns), use_threads=False):
            sid = batch.column("session_id")
            if pa.types.is_dictionary(sid.type):
                sid = sid.cast(sid.type.value_type)
            mask = pc.is_in(sid.cast(pa.string()), value_set=want)
            if orphans:
                mask = pc.or_(mask, pc.invert(pc.is_in(sid.cast(pa.string()), value_set=known)))
            mask = pc.fill_null(mask, False)
            picked = pc.indices_nonzero(mask)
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


def check_part(task: PartTask) -> PartReport:
    """The map files, ego states and frames of one part of a folder (see :func:`scan_folder`)."""
    rep = PartReport()
    for m in task.maps:
        rep.maps += check_map_file(task.log_dir, m)
    if not task.sessions and not task.orphans:
        return rep
    ego = frames = None
    if task.ego_columns is not None:
        try:
            ego = read_session_rows(
                task.log_dir,
                EGO_STATES_FILE,
                task.ego_columns,
                task.sessions,
                task.orphans,
                task.listed,
                categorical=("session_id", "map_id", "road_type"),
            )
        except (pa.ArrowException, OSError) as err:
            rep.unreadable[EGO_STATES_FILE] = _defect(
                EGO_STATES_FILE, "unreadable_table", f"{EGO_STATES_FILE} cannot be read: {err}"
            )
    if task.frame_columns is not None:
        try:
            frames = read_session_rows(
                task.log_dir, FRAMES_FILE, task.frame_columns, task.sessions, task.orphans, task.listed
            )
        except (pa.ArrowException, OSError) as err:
            rep.unreadable[FRAMES_FILE] = _defect(
                FRAMES_FILE, "unreadable_table", f"{FRAMES_FILE} cannot be read: {err}"
            )
    map_ids = None if task.map_ids is None else set(task.map_ids)
    if ego is not None:
        log.info("checking %d ego states of %d sessions", len(ego), len(task.sessions))
        rep.ego = check_ego_states(ego, task.sessions, map_ids, task.max_speed_mps, task.max_jump_slack_m)
        if "map_id" in ego:
            pairs = ego[["session_id", "map_id"]].drop_duplicates().astype(object).dropna()
            rep.session_maps = [
                (str(s), str(m)) for s, m in zip(pairs["session_id"], pairs["map_id"], strict=True)
            ]
    if frames is not None:
        state_keys = ego if ego is not None and "state_index" in ego else None
        cams = list(task.camera_names) if task.camera_names is not None else None
        rep.frame_index = check_frame_index(frames, task.sessions, state_keys, cams)
        log.info(
            "checking %d frames (%s)", len(frames), "decoding" if task.decode_frames else "existence only"
        )
        rep.frame_files = check_frame_files(
            frames, task.log_dir, task.decode_frames, task.camera_sizes, task.threads
        )
    return rep


def merge_parts(scan: FolderScan, parts: Sequence[PartReport]) -> FolderReport:
    """One report from the parts, in an order that does not depend on how the folder was cut.

    Folder-wide defects first, then map files (in map order), cameras, and the ego, frame-index and
    frame-file defects, each family ordered by the session's place in sessions.parquet (unlisted last).
    """
    rank: dict[str, int] = {}
    for s in scan.session_ids:
        rank.setdefault(s, len(rank))

    def by_session(items: list[Defect]) -> list[Defect]:
        return sorted(items, key=lambda d: rank.get(d.session_id, len(rank)) if d.session_id else len(rank))

    unreadable: dict[str, Defect] = {}
    for p in parts:
        for name, d in p.unreadable.items():
            unreadable.setdefault(name, d)
    defects = list(scan.head) + [unreadable[n] for n in schema.TABLES if n in unreadable]
    defects += [d for p in parts for d in p.maps]
    defects += scan.camera_defects
    for family in ("ego", "frame_index", "frame_files"):
        defects += by_session([d for p in parts for d in getattr(p, family)])
    session_maps = {s: set(m) for s, m in scan.session_maps.items()}
    for p in parts:
        for s, m in p.session_maps:
            session_maps.setdefault(s, set()).add(m)
    return FolderReport(defects=defects, sessions=quarantine(defects, scan.session_ids, session_maps))


def check_folder(
    log_dir: Path,
    max_speed_mps: float,
    max_jump_slack_m: float,
    decode_frames: bool = True,
    workers: int | None = None,
) -> FolderReport:
    """Run every check on ``log_dir``; a missing or malformed table skips only the checks that need it.

    One part holding every map and session: the sharded validate stage runs the same pieces part by part.
    """
    scan = scan_folder(log_dir)
    task = part_task(
        scan,
        sorted(scan.map_ids or ()),
        list(dict.fromkeys(scan.session_ids)),
        True,
        max_speed_mps,
        max_jump_slack_m,
        decode_frames,
        workers,
    )
    return merge_parts(scan, [check_part(task)])
