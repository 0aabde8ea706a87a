"""Training and evaluation samples: one per camera frame, with its action, kinematics and future path.

A sample is a frame state of the selection (a rung's segments, or whole val/test sessions) that has every
camera, a *labelled* row in the label table and 3 s of future ego states. Its target is 15 waypoints at
5 Hz (0.2 ... 3.0 s ahead), interpolated in time from the 10 Hz ego states and rotated into the ego frame
of the frame state (x forward, y left). Every frame left out is counted by reason.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.geo.odd_classes import state_daylight
from e2e_scale.logs import schema

HORIZON_S = 3.0
WAYPOINT_HZ = 5.0
LABEL_COLUMNS = (
    "session_id",
    "state_index",
    "status",
    "reason",
    "action",
    "action_distance_m",
    "action_angle_deg",
    "lane_sequence_id",
    "match_score",
)
EGO_COLUMNS = schema.column_names(schema.EGO_STATES, without=("map_id",))
FRAME_COLUMNS = ["session_id", "state_index", "camera"]  # what sample building reads of frames.parquet
SPILL_FILE = "waypoints.f32"  # build_chunked's memory-mapped waypoints (N, T, 2) float32
TABLE_SPILL_FILE = "samples.arrow"  # build_chunked's sample table, an Arrow IPC file read memory-mapped


def waypoint_times(horizon_s: float = HORIZON_S, rate_hz: float = WAYPOINT_HZ) -> np.ndarray:
    """Future times of the waypoints [s]: 0.2, 0.4, ..., 3.0 by default."""
    n = round(horizon_s * rate_hz)
    return np.arange(1, n + 1) / rate_hz


def future_waypoints(
    t: np.ndarray, x: np.ndarray, y: np.ndarray, heading: np.ndarray, at: np.ndarray, times: np.ndarray
) -> np.ndarray:
    """(len(at), T, 2) future positions in the ego frame of states ``at`` of one session (time-sorted).

    Positions are linearly interpolated at ``t[at] + times``; callers drop states without enough future.
    """
    tq = t[at][:, None] + times[None, :]
    fx = np.interp(tq, t, x) - x[at][:, None]
    fy = np.interp(tq, t, y) - y[at][:, None]
    c, s = np.cos(heading[at])[:, None], np.sin(heading[at])[:, None]
    return np.stack([c * fx + s * fy, -s * fx + c * fy], axis=-1)


@dataclass
class SampleSet:
    """Samples as a table (one row each) plus their target waypoints, and what was left out."""

    table: pd.DataFrame  # session_id, state_index, action, distance, angle, v, a, j, ODD classes
    waypoints: np.ndarray  # (N, T, 2) float32 [m], ego frame
    excluded: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.table)


def frame_states(frames: pd.DataFrame, cameras: Sequence[str]) -> pd.DataFrame:
    """(session_id, state_index) that have a frame of every camera."""
    f = frames[frames["camera"].isin(list(cameras))]
    n_cam = f.groupby(["session_id", "state_index"], sort=False)["camera"].nunique()
    return n_cam[n_cam == len(cameras)].index.to_frame(index=False)


def select_states(states: pd.DataFrame, segments: pd.DataFrame | None, sessions: Sequence[str] | None):
    """Frame states inside rung segments ([start_state, end_state)) or inside the listed sessions."""
    if segments is not None:
        m = states.merge(segments[["session_id", "start_state", "end_state"]], on="session_id")
        inside = (m["state_index"] >= m["start_state"]) & (m["state_index"] < m["end_state"])
        return m.loc[inside, ["session_id", "state_index"]].drop_duplicates().reset_index(drop=True)
    keep = states["session_id"].isin(list(sessions or []))
    return states[keep].reset_index(drop=True)


def build_samples(
    ego: pd.DataFrame,
    sessions: pd.DataFrame,
    frames: pd.DataFrame,
    labels: pd.DataFrame,
    cameras: Sequence[str],
    segments: pd.DataFrame | None = None,
    session_ids: Sequence[str] | None = None,
    horizon_s: float = HORIZON_S,
    rate_hz: float = WAYPOINT_HZ,
) -> SampleSet:
    """The samples of a selection; ``excluded`` counts frames without cameras, label or future."""
    states = frame_states(frames, cameras)
    chosen = select_states(states, segments, session_ids)
    any_camera = frames.drop_duplicates(["session_id", "state_index"])[["session_id", "state_index"]]
    excluded = {
        "missing_camera": len(select_states(any_camera, segments, session_ids)) - len(chosen),
        "no_label_row": 0,
        "unlabelled": 0,
        "no_future": 0,
    }
    lab = labels[list(LABEL_COLUMNS)]
    m = chosen.merge(lab, on=["session_id", "state_index"], how="left")
    no_row = m["status"].isna()
    unl = ~no_row & (m["status"] != "labelled")
    excluded["no_label_row"] = int(no_row.sum())
    excluded["unlabelled"] = int(unl.sum())
    m = m[~no_row & ~unl].reset_index(drop=True)

    times = waypoint_times(horizon_s, rate_hz)
    ego = ego[ego["session_id"].isin(m["session_id"].unique())]
    ego = ego.sort_values(["session_id", "state_index"], kind="stable")
    parts, wps = [], []
    for sid, g in m.groupby("session_id", sort=True):
        e = ego[ego["session_id"] == sid]
        t = e["timestamp_s"].to_numpy(float)
        pos = np.searchsorted(e["state_index"].to_numpy(), g["state_index"].to_numpy())
        pos = np.clip(pos, 0, len(e) - 1)
        found = e["state_index"].to_numpy()[pos] == g["state_index"].to_numpy()
        ok = found & (t[pos] + horizon_s <= t[-1] + 1e-6)
        excluded["no_future"] += int((~ok).sum())
        g, pos = g[ok], pos[ok]
        if not len(g):
            continue
        wps.append(
            future_waypoints(
                t, e["x"].to_numpy(float), e["y"].to_numpy(float), e["heading"].to_numpy(float), pos, times
            )
        )
        rows = e.iloc[pos]
        g = g.assign(
            timestamp_s=rows["timestamp_s"].to_numpy(float),
            speed_mps=rows["speed_mps"].to_numpy(float),
            accel_mps2=rows["accel_mps2"].to_numpy(float),
            jerk_mps3=rows["jerk_mps3"].to_numpy(float),
            road_type=rows["road_type"].to_numpy(),
            daylight=state_daylight(sessions, rows) if len(rows) else [],
        )
        parts.append(g)
    if parts:
        table = pd.concat(parts, ignore_index=True)
        surface = sessions.set_index("session_id")["road_surface"]
        table["surface"] = table["session_id"].map(surface).to_numpy()
        waypoints = np.concatenate(wps).astype(np.float32)
    else:
        table = pd.DataFrame(columns=[*LABEL_COLUMNS, "timestamp_s", "speed_mps", "accel_mps2", "jerk_mps3"])
        waypoints = np.zeros((0, len(times), 2), np.float32)
    return SampleSet(table.reset_index(drop=True), waypoints, excluded)


def build_chunked(
    source: Path,
    labels: Callable[[Sequence[str]], pd.DataFrame],
    cameras: Sequence[str],
    segments: pd.DataFrame | None = None,
    session_ids: Sequence[str] | None = None,
    spill: Path | None = None,
    chunk_rows: int | None = None,
) -> SampleSet:
    """:func:`build_samples` of a log folder, a chunk of whole sessions at a time (about ``chunk_rows``
    ego states, :data:`e2e_scale.logs.io.CHUNK_ROWS` by default): only a chunk's ego states, frames and
    label rows (``labels(sessions)``: the frame rows of those sessions) are in memory, and the result is
    the same sample set, row for row (samples come in session order, and no sample needs another
    session). With ``spill`` the waypoints go to ``spill/waypoints.f32`` and the table to
    ``spill/samples.arrow`` (Arrow IPC) chunk by chunk, and both come back memory-mapped: the waypoints
    and the table's text columns (its larger part) are then paged from disk, not held; only the
    table's numeric columns are copied into memory."""
    from e2e_scale.logs import io

    sessions = io.read_table(source, "sessions.parquet")
    chosen = segments["session_id"].unique() if segments is not None else session_ids
    ego_index = io.row_groups(source, "ego_states.parquet")
    frame_index = io.row_groups(source, "frames.parquet")
    wanted = sorted(set(chosen or []) & set(frame_index.groups))  # no frame: no sample, nothing excluded
    excluded = {"missing_camera": 0, "no_label_row": 0, "unlabelled": 0, "no_future": 0}
    tables, wps, n = [], [], 0
    empty = None
    sink = None
    table_sink = _TableSpill(spill / TABLE_SPILL_FILE) if spill is not None else None
    if spill is not None:
        spill.mkdir(parents=True, exist_ok=True)
        sink = (spill / SPILL_FILE).open("wb")
    try:
        for ids in ego_index.chunks(wanted, chunk_rows):
            part = build_samples(
                io.read_sessions(source, "ego_states.parquet", EGO_COLUMNS, ids, ego_index),
                sessions,
                io.read_sessions(source, "frames.parquet", FRAME_COLUMNS, ids, frame_index),
                labels(ids),
                cameras,
                None if segments is None else segments[segments["session_id"].isin(ids)],
                None if segments is not None else ids,
            )
            for k, v in part.excluded.items():
                excluded[k] += v
            if not len(part):
                empty = part
                continue
            n += len(part)
            if sink is not None and table_sink is not None:
                sink.write(np.ascontiguousarray(part.waypoints, np.float32).tobytes())
                table_sink.write(part.table)
            else:
                tables.append(part.table)
                wps.append(part.waypoints)
    finally:
        if sink is not None:
            sink.close()
        if table_sink is not None:
            table_sink.close()
    times = waypoint_times()
    if not n:
        base = empty or build_samples(
            pd.DataFrame(columns=EGO_COLUMNS),
            sessions,
            pd.DataFrame(columns=FRAME_COLUMNS),
            pd.DataFrame(columns=list(LABEL_COLUMNS)),
            cameras,
        )
        return SampleSet(base.table, base.waypoints, excluded)
    if spill is not None:
        table = _TableSpill.read(spill / TABLE_SPILL_FILE)
        waypoints = np.memmap(spill / SPILL_FILE, np.float32, "c", shape=(n, len(times), 2))
    else:
        table = tables[0] if len(tables) == 1 else pd.concat(tables, ignore_index=True)
        waypoints = np.concatenate(wps)
    return SampleSet(table.reset_index(drop=True), waypoints, excluded)


class _TableSpill:
    """Sample tables appended to one Arrow IPC file (the first chunk's column types for all) and read
    back memory-mapped: the text columns stay views of the file (zero-copy), so the table's memory does
    not grow with its rows the way a list of DataFrames does."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.writer = None
        self.schema = None

    def write(self, df: pd.DataFrame) -> None:
        import pyarrow as pa

        table = pa.Table.from_pandas(df, preserve_index=False)
        if self.writer is None:
            self.schema = table.schema
            self.writer = pa.ipc.new_file(str(self.path), self.schema)
        self.writer.write_table(table.cast(self.schema))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    @staticmethod
    def read(path: Path) -> pd.DataFrame:
        import pyarrow as pa

        return pa.ipc.open_file(pa.memory_map(str(path))).read_all().to_pandas()


def read_log_tables(
    source: Path, session_ids: Sequence[str] | None = None
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(sessions, ego states with the columns samples need, frames) of a log folder: what
    ``build_samples`` reads, loaded once by each consumer of a trained run. With ``session_ids`` (a
    rung's sessions) only their ego states and frames are read: the same samples, at the rung's memory."""
    from e2e_scale.logs import io

    return (
        io.read_table(source, "sessions.parquet"),
        io.read_table(source, "ego_states.parquet", columns=EGO_COLUMNS, sessions=session_ids),
        io.read_table(source, "frames.parquet", sessions=session_ids),
    )
