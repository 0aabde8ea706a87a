"""Checks of maps.parquet and the map files: unique ids, WGS84 origins, readable VectorMaps, lane graphs."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.logs import io
from e2e_scale.logs.checks.defects import Defect, Rows, defect, fmt
from e2e_scale.logs.checks.lanes import check_lane_geometry
from e2e_scale.logs.maps import DroppedRef, read_vector_map
from e2e_scale.logs.schema import MAPS_FILE


def check_map_table(maps: pd.DataFrame, file: str = MAPS_FILE) -> list[Defect]:
    """Unique map ids and a WGS84 origin for every map row."""
    mid = maps["map_id"].astype(object)
    rows = Rows(maps, file, map_id=mid)
    out = rows.defects(
        mid.duplicated(keep=False).to_numpy(),
        "duplicate_map_id",
        lambda i: f"map_id {mid.iat[i]!r} is listed more than once",
    )
    if "origin_lat" in maps and "origin_lon" in maps:
        lat = maps["origin_lat"].to_numpy(dtype=np.float64, na_value=np.nan)
        lon = maps["origin_lon"].to_numpy(dtype=np.float64, na_value=np.nan)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
        out += rows.defects(
            ~ok, "bad_map_origin", lambda i: f"origin ({fmt(lat[i])}, {fmt(lon[i])}) is not a WGS84 position"
        )
    return out


@dataclass(frozen=True)
class LaneRefs:
    """A lane's id and the lane ids it refers to (what the reference checks need of a RoadLane)."""

    id: str
    next_lanes: frozenset[str] = field(default_factory=frozenset)
    prev_lanes: frozenset[str] = field(default_factory=frozenset)
    adj_lanes_left: frozenset[str] = field(default_factory=frozenset)
    adj_lanes_right: frozenset[str] = field(default_factory=frozenset)


@dataclass(frozen=True)
class LaneLimits:
    """Tolerances of the lane-graph geometry checks (validate.max_successor_gap_m, ...)."""

    max_successor_gap_m: float = 2.0
    max_neighbour_angle_deg: float = 90.0


def check_lanes(
    map_id: str, lanes: Sequence[Any], file: str, limits: LaneLimits | None = None
) -> list[Defect]:
    """A map has lanes, its successors connect and its neighbours run the same way.

    ``lanes``: trajdata RoadLanes, or :class:`LaneRefs` (no geometry: only the lane count is checked).
    References to lanes outside the map are not defects: :func:`e2e_scale.logs.maps.read_vector_map`
    drops them (see :func:`dropped_note`).
    """
    if not lanes:
        return [defect(file, "no_lanes", f"map '{map_id}' has no lanes", map_id=map_id)]
    limits = limits or LaneLimits()
    return check_lane_geometry(
        map_id, lanes, file, limits.max_successor_gap_m, limits.max_neighbour_angle_deg
    )


def dropped_note(map_id: str, dropped: Sequence[DroppedRef], file: str) -> list[Defect]:
    """The information record of a map's dropped references (none: no record): count and a few examples."""
    if not dropped:
        return []
    shown = ", ".join(f"{d.lane_id}.{d.attr} -> {d.ref}" for d in dropped[:3])
    more = f" and {len(dropped) - 3} more" if len(dropped) > 3 else ""
    return [
        defect(
            file,
            "dropped_lane_refs",
            f"{len(dropped)} reference(s) to lanes outside map '{map_id}' dropped ({shown}{more})",
            map_id=map_id,
        )
    ]


@dataclass
class MapFileCheck:
    """What checking one map file found: defects, information notes and the dropped-reference count."""

    defects: list[Defect]
    notes: list[Defect]
    dropped: int = 0


def check_map_file(log_dir: Path, map_id: str, limits: LaneLimits | None = None) -> MapFileCheck:
    """The map file exists, reads back as a trajdata VectorMap, and its lane graph is consistent."""
    path = io.map_file(log_dir, map_id)
    rel = os.path.relpath(path, log_dir)
    if not path.is_file():
        return MapFileCheck(
            [defect(rel, "missing_map_file", f"map '{map_id}' has no file {rel}", map_id=map_id)], []
        )
    try:
        read = read_vector_map(path)
    except Exception as err:
        return MapFileCheck(
            [
                defect(
                    rel,
                    "unreadable_map",
                    f"{rel} is not a trajdata VectorMap: {type(err).__name__}: {err}",
                    map_id=map_id,
                )
            ],
            [],
        )
    return MapFileCheck(
        check_lanes(map_id, read.lanes, rel, limits),
        dropped_note(map_id, read.dropped, rel),
        read.dropped_count,
    )
