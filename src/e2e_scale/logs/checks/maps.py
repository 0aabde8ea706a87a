"""Checks of maps.parquet and the map files: unique ids, WGS84 origins, readable VectorMaps, lane refs."""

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
from e2e_scale.logs.schema import MAPS_FILE

_LANE_REFS = ("next_lanes", "prev_lanes", "adj_lanes_left", "adj_lanes_right")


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
        return [defect(file, "no_lanes", f"map '{map_id}' has no lanes", map_id=map_id)]
    ids = {lane.id for lane in lanes}
    out = []
    for lane in lanes:
        for attr in _LANE_REFS:
            for ref in sorted(set(getattr(lane, attr)) - ids):
                out.append(
                    defect(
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
        return [defect(rel, "missing_map_file", f"map '{map_id}' has no file {rel}", map_id=map_id)]
    try:
        vec_map = io.load_vector_map(path)
    except Exception as err:
        return [
            defect(
                rel,
                "unreadable_map",
                f"{rel} is not a trajdata VectorMap: {type(err).__name__}: {err}",
                map_id=map_id,
            )
        ]
    from trajdata.maps.vec_map_elements import MapElementType

    lanes = list(vec_map.elements.get(MapElementType.ROAD_LANE, {}).values())
    return check_lanes(map_id, lanes, rel)
