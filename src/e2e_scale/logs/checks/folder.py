"""The whole folder: a cheap folder-wide scan, per-part checks of maps, ego states and frames, and the merge.

What a defect costs follows from its record:

* a **structural** defect (:data:`STRUCTURAL_CHECKS`) makes the whole folder unusable;
* a defect with a ``session_id`` quarantines that session;
* a defect with only a ``map_id`` quarantines every session driven on that map;
* anything else (rows that refer to sessions the folder does not have) is reported and quarantines nothing.

Information (:data:`INFO_DESCRIPTIONS`: a pose-only log, a folder without maps, lane references dropped
from a map crop) is reported apart from the defects and costs nothing.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pyarrow as pa

from e2e_scale.fields import pick
from e2e_scale.logs import framestore, io, schema
from e2e_scale.logs.checks.cameras import check_cameras
from e2e_scale.logs.checks.defects import STRUCTURAL_CHECKS, Defect, defect
from e2e_scale.logs.checks.ego import check_ego
from e2e_scale.logs.checks.frames import check_frame_files, check_frame_index
from e2e_scale.logs.checks.maps import LaneLimits, check_map_file, check_map_table
from e2e_scale.logs.checks.motion import EgoLimits
from e2e_scale.logs.checks.quarantine import quarantine
from e2e_scale.logs.checks.sessions import check_sessions
from e2e_scale.logs.checks.tables import (
    check_columns,
    open_table,
    read_session_rows,
    read_with_provenance,
    usable_columns,
)
from e2e_scale.logs.schema import CAMERAS_FILE, EGO_STATES_FILE, FRAMES_FILE, MAPS_FILE, SESSIONS_FILE

log = logging.getLogger(__name__)

#: columns the ego-state checks read (all of the contract's); a missing one is reported once by the
#: structure check and skips only the checks that need it
_EGO_COLUMNS = tuple(schema.column_names(schema.EGO_STATES))


@dataclass
class FolderReport:
    """Everything validate found in one folder."""

    defects: list[Defect]
    sessions: pd.DataFrame  # session_id, status, reason, state_rate_hz
    notes: list[Defect] = field(default_factory=list)  # information (INFO_DESCRIPTIONS), not defects
    dropped_lane_refs: dict[str, int] = field(default_factory=dict)  # map -> references dropped on reading
    pose_only: bool = False  # no frames or cameras (train, evaluate and closed-loop refuse the folder)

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

    def notes_by_check(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for d in self.notes:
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
    notes: list[Defect] = field(default_factory=list)  # pose-only, no maps
    map_origins: dict[str, tuple[float, float]] = field(default_factory=dict)  # map -> (lat, lon)
    pose_only: bool = False
    # table -> which row groups hold each session (ego states, frames); absent: a part scans the table
    row_groups: dict[str, io.RowGroups] = field(default_factory=dict)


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
    limits: EgoLimits = field(default_factory=EgoLimits)
    lane_limits: LaneLimits = field(default_factory=LaneLimits)
    map_origins: dict[str, tuple[float, float]] = field(default_factory=dict)
    # table -> (file -> the row groups this part reads); absent: the part scans the whole table
    groups: dict[str, dict[str, tuple[int, ...]]] = field(default_factory=dict)


@dataclass
class PartReport:
    """What one part found, by the check family, for :func:`merge_parts`."""

    maps: list[Defect] = field(default_factory=list)
    ego: list[Defect] = field(default_factory=list)
    frame_index: list[Defect] = field(default_factory=list)
    frame_files: list[Defect] = field(default_factory=list)
    unreadable: dict[str, Defect] = field(default_factory=dict)  # table -> its read error
    session_maps: list[tuple[str, str]] = field(default_factory=list)  # (session, map) of ego states
    notes: list[Defect] = field(default_factory=list)  # maps' dropped references
    dropped: dict[str, int] = field(default_factory=dict)  # map -> references dropped
    rates: dict[str, float] = field(default_factory=dict)  # session -> measured state rate [Hz]


_TABLE_KEYS = {
    SESSIONS_FILE: "session_id",
    EGO_STATES_FILE: "session_id",
    FRAMES_FILE: "session_id",
    CAMERAS_FILE: "camera",
    MAPS_FILE: "map_id",
}


def _optional_groups(log_dir: Path) -> tuple[set[str], list[Defect], list[Defect], bool, bool]:
    """The tables of the optional groups that are absent by design, the structural defects of a group
    that is half there, the information notes, and whether the log is pose-only / has maps."""
    skip: set[str] = set()
    head: list[Defect] = []
    notes: list[Defect] = []
    cams = {name: (log_dir / name).exists() for name in schema.CAMERA_GROUP}
    pose_only = not any(cams.values())
    if pose_only:
        skip |= {schema.FRAMES_FILE, schema.CAMERAS_FILE}
        notes.append(
            defect(
                schema.FRAMES_FILE,
                "pose_only",
                "pose-only log: no frames.parquet, frames/ or cameras.parquet (validate, split, make-splits "
                "and label use it; train, evaluate and closed-loop need camera frames)",
            )
        )
    elif not all(cams.values()):
        missing = [n for n, there in cams.items() if not there]
        present = [n for n, there in cams.items() if there]
        skip |= {n for n in missing if n.endswith(".parquet")}
        head.append(
            defect(
                missing[0],
                "incomplete_cameras",
                f"{', '.join(present)} present but {', '.join(missing)} missing: the camera tables and "
                "frames/ are all present (a camera log) or all absent (a pose-only log)",
            )
        )
    has_maps = (log_dir / schema.MAPS_FILE).exists()
    if not has_maps:
        skip.add(schema.MAPS_FILE)
        if (log_dir / "maps").exists():
            head.append(
                defect(
                    schema.MAPS_FILE,
                    "incomplete_maps",
                    "maps/ present but maps.parquet missing: list the maps (map_id, origin) or remove maps/",
                )
            )
        else:
            notes.append(
                defect(
                    schema.MAPS_FILE,
                    "no_maps",
                    "no maps.parquet or maps/: every session must be map-less (null map_id; x/y on the "
                    "tangent plane at its first state)",
                )
            )
    return skip, head, notes, pose_only, has_maps


def scan_folder(log_dir: Path) -> FolderScan:
    """Structure of every table, and the checks of sessions, maps and cameras tables (no ego, no frames)."""
    log_dir = Path(log_dir)
    skip, head, notes, pose_only, has_maps = _optional_groups(log_dir)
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
        if name in skip:
            continue
        dataset, errs = open_table(log_dir, name)
        head += errs
        if dataset is None:
            continue
        head += check_columns(name, dataset.schema, required)
        usable = usable_columns(dataset.schema, required, wanted[name])
        if name == FRAMES_FILE:  # a sharded log's index (logs/framestore.py): checked by shard and member
            usable += [c for c in framestore.SHARD_COLUMNS if c in dataset.schema.names]
        if _TABLE_KEYS[name] not in usable:
            continue
        if name in cols:
            cols[name] = tuple(usable)
            continue
        try:
            small[name] = read_with_provenance(dataset, log_dir, name, usable)
        except (pa.ArrowException, OSError) as err:
            head.append(defect(name, "unreadable_table", f"{name} cannot be read: {err}"))

    sessions, cameras, maps = small[SESSIONS_FILE], small[CAMERAS_FILE], small[MAPS_FILE]
    session_ids = list(sessions["session_id"].dropna().astype(str)) if sessions is not None else []
    map_ids = set(maps["map_id"].dropna().astype(str)) if maps is not None else None
    if not has_maps:
        map_ids = set()  # no maps by design: every named map is unknown
    origins: dict[str, tuple[float, float]] = {}
    if maps is not None and {"origin_lat", "origin_lon"} <= set(maps.columns):
        for m, la, lo in zip(maps["map_id"], maps["origin_lat"], maps["origin_lon"], strict=True):
            if pd.notna(m) and pd.notna(la) and pd.notna(lo):
                origins.setdefault(str(m), (float(la), float(lo)))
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
    indexes: dict[str, io.RowGroups] = {}
    for name in (EGO_STATES_FILE, FRAMES_FILE):
        if cols[name] is not None:
            # unreadable: no index; the part that reads the table reports it
            with contextlib.suppress(pa.ArrowException, OSError, ValueError):
                indexes[name] = io.row_groups(log_dir, name, listed=session_ids)
    return FolderScan(
        log_dir=log_dir,
        row_groups=indexes,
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
        notes=notes,
        map_origins=origins,
        pose_only=pose_only,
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
    limits: EgoLimits | None = None,
    lane_limits: LaneLimits | None = None,
) -> PartTask:
    """The task that checks ``maps`` and ``sessions`` of a scanned folder."""
    return PartTask(
        maps=tuple(maps),
        sessions=tuple(sessions),
        orphans=orphans,
        listed=frozenset(scan.session_ids),
        map_ids=None if scan.map_ids is None else frozenset(scan.map_ids),
        **pick(scan, "log_dir", "ego_columns", "frame_columns", "camera_names", "camera_sizes"),
        max_speed_mps=max_speed_mps,
        max_jump_slack_m=max_jump_slack_m,
        decode_frames=decode_frames,
        threads=threads,
        limits=limits or EgoLimits(),
        lane_limits=lane_limits or LaneLimits(),
        map_origins=dict(scan.map_origins),
        groups={
            name: {index.files[f]: rgs for f, rgs in index.of(sessions, orphans).items()}
            for name, index in scan.row_groups.items()
        },
    )


def check_part(task: PartTask) -> PartReport:
    """The map files, ego states and frames of one part of a folder (see :func:`scan_folder`)."""
    rep = PartReport()
    for m in task.maps:
        found = check_map_file(task.log_dir, m, task.lane_limits)
        rep.maps += found.defects
        rep.notes += found.notes
        rep.dropped[m] = found.dropped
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
                groups=task.groups.get(EGO_STATES_FILE),
            )
        except (pa.ArrowException, OSError) as err:
            rep.unreadable[EGO_STATES_FILE] = defect(
                EGO_STATES_FILE, "unreadable_table", f"{EGO_STATES_FILE} cannot be read: {err}"
            )
    if task.frame_columns is not None:
        try:
            frames = read_session_rows(
                task.log_dir,
                FRAMES_FILE,
                task.frame_columns,
                task.sessions,
                task.orphans,
                task.listed,
                groups=task.groups.get(FRAMES_FILE),
            )
        except (pa.ArrowException, OSError) as err:
            rep.unreadable[FRAMES_FILE] = defect(
                FRAMES_FILE, "unreadable_table", f"{FRAMES_FILE} cannot be read: {err}"
            )
    map_ids = None if task.map_ids is None else set(task.map_ids)
    if ego is not None:
        log.info("checking %d ego states of %d sessions", len(ego), len(task.sessions))
        found_ego = check_ego(
            ego,
            task.sessions,
            map_ids,
            task.max_speed_mps,
            task.max_jump_slack_m,
            task.limits,
            task.map_origins,
        )
        rep.ego, rep.rates = found_ego.defects, found_ego.rates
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
    rates: dict[str, float] = {}
    dropped: dict[str, int] = {}
    for p in parts:
        for s, m in p.session_maps:
            session_maps.setdefault(s, set()).add(m)
        rates.update(p.rates)
        dropped.update(p.dropped)
    verdicts = quarantine(defects, scan.session_ids, session_maps)
    structural = [d for d in defects if d.check in STRUCTURAL_CHECKS]
    if structural:
        # a folder that is not usable has no usable session, whatever the per-session checks said
        why = f"folder not usable: {len(structural)} structural defect(s)"
        verdicts["reason"] = [why if not r else f"{why}; {r}" for r in verdicts["reason"]]
        verdicts["status"] = "quarantined"
    verdicts["state_rate_hz"] = verdicts["session_id"].map(rates).astype(float)
    notes = list(scan.notes) + [n for m in sorted(dropped) for p in parts for n in p.notes if n.map_id == m]
    return FolderReport(
        defects=defects,
        sessions=verdicts,
        notes=notes,
        dropped_lane_refs={m: n for m, n in sorted(dropped.items()) if n},
        pose_only=scan.pose_only,
    )


def check_folder(
    log_dir: Path,
    max_speed_mps: float,
    max_jump_slack_m: float,
    decode_frames: bool = True,
    workers: int | None = None,
    limits: EgoLimits | None = None,
    lane_limits: LaneLimits | None = None,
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
        limits,
        lane_limits,
    )
    return merge_parts(scan, [check_part(task)])
