"""Converted units into a log folder (docs/data-format.md, log contract v2): the one writer every format uses.

A task converts a run of units and writes what is a file of its own (map protobufs, camera frames) under
the task's output folder. Its ego states go, a chunk of states at a time, into a part file of the task
(``.ego-parts/``), which :func:`write_log` streams into ``ego_states.parquet`` in unit order: memory holds
a chunk, not the states of a unit or of the import. The other tables (a row per session, frame, map) come
back as DataFrames and are concatenated in unit order, so the folder is the same however the units were
cut over processes and jobs. A log without
cameras has no ``frames.parquet``, ``frames/`` or ``cameras.parquet``; a log without maps has no
``maps.parquet`` or ``maps/`` and its sessions' ``map_id`` is null.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pyarrow as pa

from e2e_scale.errors import UserError
from e2e_scale.importers.base import Converted, Format, Session, Unit, UnitError
from e2e_scale.importers.spool import (  # noqa: F401  (ego_table, EGO_PARTS: the writer's API)
    EGO_PARTS,
    StateSpool,
    ego_part_name,
    ego_table,
    extent,
    write_ego_states,
)
from e2e_scale.logs import framestore, io, schema

log = logging.getLogger(__name__)

#: importer.on_error: stop at the first unit that cannot be converted, or quarantine it and go on
ON_ERROR = ("fail", "skip")
#: the file in the log folder listing the quarantined units (unit, path, reason, message)
QUARANTINE_FILE = "quarantined.json"


@dataclass
class ImportTask:
    """A run of units to convert in one process (picklable: the format node is a plain dataclass)."""

    fmt: Format
    source: str
    units: list[Unit]
    out: str
    link_frames: bool = True
    frames_layout: str = "files"  # files | shards (logs/framestore.py)
    shard_bytes: int = framestore.DEFAULT_SHARD_BYTES  # target size of a frame shard [bytes]
    on_error: str = "fail"  # fail | skip (ON_ERROR)
    chunk_states: int = io.CHUNK_ROWS  # states computed and written at a time [states]


@dataclass
class TaskResult:
    """The tables of a task's units, in unit order, and what they dropped or repaired; the ego states are
    in the part file ``ego_part`` (relative to the output folder; None when the task made no state)."""

    units: list[str]
    sessions: pd.DataFrame
    ego_part: str | None
    ego_states: int
    frames: pd.DataFrame
    cameras: pd.DataFrame
    maps: pd.DataFrame
    stats: dict[str, int] = field(default_factory=dict)
    #: map id -> what building that map dropped or repaired (counted once per map over all tasks)
    map_stats: dict[str, dict[str, int]] = field(default_factory=dict)
    #: the units left out under on_error=skip: {"unit", "path", "reason", "message"}
    quarantined: list[dict] = field(default_factory=list)
    #: each unit's ``Converted.sampling`` with its ``unit`` id, where the format measured it
    sampling: list[dict] = field(default_factory=list)


def convert_unit(fmt: Format, source: Path, unit: Unit) -> Converted:
    """``fmt.convert`` of one unit; whatever a damaged unit makes a reader raise becomes a
    :class:`UnitError` naming the unit's file (the traceback goes to the debug log)."""
    try:
        return fmt.convert(source, unit)
    except UserError:
        raise
    except Exception as err:  # a reader's own exception on bytes it cannot take: one line, not a traceback
        log.debug("unit %s of %s", unit.id, source, exc_info=True)
        text = " ".join(str(err).split())[:300]
        raise UnitError(
            f"import format={fmt.name}: {source / unit.path}: cannot convert it "
            f"({type(err).__name__}: {text})",
            "unreadable",
        ) from None


def session_row(s: Session, duration_s: float | None = None, distance_m: float | None = None) -> dict:
    """sessions.parquet's row of a converted session (duration and distance from its states, or as
    :class:`StateSpool` measured them while writing a lazy session's)."""
    if duration_s is None or distance_m is None:
        duration_s, distance_m = extent(s.track)
    return {
        "session_id": s.session_id,
        "region": s.region,
        "country": s.country,
        "map_id": s.map_id,
        "start_time_utc": s.start_time_utc,
        "duration_s": duration_s,
        "distance_m": distance_m,
        "road_surface": s.road_surface,
    }


def _frame(rows: list[dict], table: pa.Schema) -> pd.DataFrame:
    """Rows as a DataFrame with the contract's columns first and the extra ones a writer added (a frame
    shard's index) after them; an empty one keeps the contract's columns too."""
    names = table.names
    if not rows:
        return pd.DataFrame({c: [] for c in names})
    extra = [c for c in rows[0] if c not in names]
    return pd.DataFrame(rows, columns=[*names, *extra])


def _by_sample(frames: list) -> list[int]:
    """Positions of a session's frames with each state's cameras together (a shard keeps a sample's
    members adjacent), otherwise in the converter's order."""
    first: dict[int, int] = {}
    for i, f in enumerate(frames):
        first.setdefault(int(f.state_index), i)
    return sorted(range(len(frames)), key=lambda i: (first[int(frames[i].state_index)], i))


def run_task(task: ImportTask) -> TaskResult:
    """Convert the task's units; maps and frames go under ``task.out``, tables come back."""
    out = Path(task.out)
    source = Path(task.source)
    sessions, frames, cameras, maps = [], [], [], []
    part = ego_part_name(task.units[0].id) if task.units else None
    spool = StateSpool(out / part, task.chunk_states) if part else None
    stats: dict[str, int] = {}
    map_stats: dict[str, dict[str, int]] = {}  # the maps this task wrote, once each (a location's map)
    frame_out = framestore.frame_writer(
        out, link=task.link_frames, layout=task.frames_layout, shard_bytes=task.shard_bytes
    )
    quarantined: list[dict] = []
    sampling: list[dict] = []
    for unit in task.units:
        try:
            conv: Converted = convert_unit(task.fmt, source, unit)
        except UnitError as err:
            if task.on_error != "skip":
                raise UnitError(
                    f"{err}; fix or remove it, or set importer.on_error=skip to import the rest without it",
                    err.reason,
                ) from None
            log.warning("import: quarantined unit %s (%s): %s", unit.id, err.reason, err)
            entry = {"unit": unit.id, "path": unit.path, "reason": err.reason, "message": str(err)}
            quarantined.append(entry)
            continue
        for k, v in conv.stats.items():
            stats[k] = stats.get(k, 0) + v
        if conv.sampling:
            sampling.append({"unit": unit.id, **conv.sampling})
        for m in conv.maps:
            if m.map_id in map_stats:  # shared by the task's earlier units: written once
                continue
            map_stats[m.map_id] = dict(m.stats)
            _save_map(m.vector_map, io.map_file(out, m.map_id))
            maps.append(
                {
                    "map_id": m.map_id,
                    "region": m.region,
                    "country": m.country,
                    "origin_lat": m.origin_lat,
                    "origin_lon": m.origin_lon,
                }
            )
        for row in conv.cameras:
            cameras.append({**row, "unit": unit.id})
        for s in conv.sessions:
            if s.n_states < 2:
                stats["sessions_too_short"] = stats.get("sessions_too_short", 0) + 1
                continue
            sessions.append(session_row(s, *_spooled(spool, s, task.fmt, source, unit)))
            rows: list[dict] = [{}] * len(s.frames)
            for i in _by_sample(s.frames):  # written sample by sample, listed in the converter's order
                f = s.frames[i]
                row = frame_out.place(s.session_id, f.camera, f.state_index, Path(f.source))
                rows[i] = {
                    "session_id": s.session_id,
                    "state_index": f.state_index,
                    "camera": f.camera,
                    **row,
                }
            frames += rows
    frame_out.close()
    written = spool.close() if spool is not None else 0
    cam = pd.DataFrame(cameras) if cameras else pd.DataFrame()
    return TaskResult(
        units=[u.id for u in task.units],
        sessions=_frame(sessions, schema.SESSIONS),
        ego_part=part if written else None,
        ego_states=written,
        frames=_frame(frames, schema.FRAMES),
        cameras=cam,
        maps=_frame(maps, schema.MAPS),
        stats=stats,
        map_stats=map_stats,
        quarantined=quarantined,
        sampling=sampling,
    )


def _spooled(
    spool: StateSpool | None, s: Session, fmt: Format, source: Path, unit: Unit
) -> tuple[float, float]:
    """The session's states into the spool; (duration, distance). Computing a lazy session's states from
    fixes already read and checked cannot fail on the data: an error there stops the import in one line."""
    assert spool is not None  # a task with sessions has units
    try:
        return spool.add(s)
    except Exception as err:
        log.debug("states of %s", s.session_id, exc_info=True)
        text = " ".join(str(err).split())[:300]
        raise UserError(
            f"import format={fmt.name}: {source / unit.path}: cannot make the states of session "
            f"{s.session_id} ({type(err).__name__}: {text})"
        ) from None


def _save_map(vec_map, path: Path) -> None:
    """Write a map through a temporary name: worker processes of one job that share a map (a location's)
    write the same bytes to the same path, and a reader never sees a half-written file."""
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    io.save_vector_map(vec_map, tmp)
    os.replace(tmp, path)


def _concat(frames: list[pd.DataFrame]) -> pd.DataFrame:
    kept = [f for f in frames if len(f)]
    if len(kept) == 1 and isinstance(kept[0].index, pd.RangeIndex) and kept[0].index.start == 0:
        return kept[0]  # one task's table (a one-process import): already what concat would give
    return pd.concat(kept, ignore_index=True) if kept else frames[0]


def write_log(results: list[TaskResult], out: Path, source: Path) -> dict[str, int]:
    """The log folder's tables from every task's result (in unit order); counts for the manifest.

    One ``cameras.parquet`` row per camera: the first unit's calibration (``calibration.parquet`` keeps
    every unit's, since real rigs are calibrated per log).
    """
    if not results:
        raise UserError(f"import: nothing to import in {source}")
    sessions = _concat([r.sessions for r in results])
    skipped = quarantined(results)
    if sessions.empty and skipped:
        raise UserError(
            f"import: every unit that had data in {source} was quarantined ({len(skipped)}; first: "
            f"{skipped[0]['message']})"
        )
    if sessions.empty:
        raise UserError(
            f"import: no session in {source} had two or more fixes; check the format= and the files"
        )
    dup = sessions["session_id"][sessions["session_id"].duplicated()]
    if len(dup):
        raise UserError(f"import: session id {dup.iloc[0]} occurs twice in {source}; rename one source file")
    sessions["start_time_utc"] = pd.to_datetime(sessions["start_time_utc"], utc=True)
    io.write_table(sessions, out / schema.SESSIONS_FILE, schema.SESSIONS)
    states = write_ego_states(results, out)
    frames = _concat([r.frames for r in results])
    cams = [r.cameras for r in results if len(r.cameras)]
    counts = {"sessions": len(sessions), "ego_states": states, "frames": len(frames), "maps": 0}
    if skipped:  # the log folder says which units it lacks and why
        import json

        (out / QUARANTINE_FILE).write_text(json.dumps(skipped, indent=1))
    if len(frames):
        calibration = pd.concat(cams, ignore_index=True)
        first = calibration.drop_duplicates("camera", keep="first").drop(columns=["unit"])
        io.write_table(first, out / schema.CAMERAS_FILE, schema.CAMERAS_TABLE)
        calibration.to_parquet(out / "calibration.parquet", index=False)
        io.write_table(frames, out / schema.FRAMES_FILE, schema.FRAMES)
        framestore.write_shard_index(out, frames)
    maps = _concat([r.maps for r in results]).drop_duplicates("map_id", keep="first")
    if len(maps):
        io.write_table(maps, out / schema.MAPS_FILE, schema.MAPS)
        counts["maps"] = len(maps)
    return counts


def merged_stats(results: list[TaskResult]) -> dict[str, int]:
    """What every task dropped or repaired, summed by reason; a map's own counts once per map id."""
    stats: dict[str, int] = {}
    seen: set[str] = set()
    for r in results:
        per_map = [s for map_id, s in getattr(r, "map_stats", {}).items() if map_id not in seen]
        seen.update(getattr(r, "map_stats", {}))
        for part in (r.stats, *per_map):
            for k, v in part.items():
                stats[k] = stats.get(k, 0) + v
    return dict(sorted(stats.items()))


def quarantined(results: list[TaskResult]) -> list[dict]:
    """The units every task quarantined, in unit order."""
    return [q for r in results for q in getattr(r, "quarantined", [])]


def quarantine_counts(results: list[TaskResult]) -> dict[str, int]:
    """Quarantined units counted by reason."""
    counts: dict[str, int] = {}
    for q in quarantined(results):
        counts[q["reason"]] = counts.get(q["reason"], 0) + 1
    return dict(sorted(counts.items()))


def fingerprint(source: Path, fmt: Format) -> str:
    """The fingerprint (names, sizes, modification times: ``logs.io.folder_fingerprint``) of the dataset
    folder's files that ``fmt`` may read (``Format.reads``)."""
    return io.folder_fingerprint(source, fmt.reads)
