"""Column contracts of the log format; docs/data-format.md explains every field."""

from __future__ import annotations

from collections.abc import Iterable

import pyarrow as pa

# the ODD values the tables may hold, defined once for synthetic and real data
from e2e_scale.geo.odd_classes import DAYLIGHT_CLASSES as DAYLIGHT_CLASSES
from e2e_scale.geo.odd_classes import ROAD_SURFACES as ROAD_SURFACES
from e2e_scale.geo.odd_classes import ROAD_TYPES as ROAD_TYPES
from e2e_scale.geo.odd_classes import UNKNOWN as UNKNOWN

#: the values the ODD columns may hold: the known classes, or ``unknown`` (balancing uses known ones only)
ROAD_TYPE_VALUES = (*ROAD_TYPES, UNKNOWN)
ROAD_SURFACE_VALUES = (*ROAD_SURFACES, UNKNOWN)

CAMERAS = ("front", "left", "right")
MANEUVER_KINDS = ("lane_change_left", "lane_change_right", "turn_left", "turn_right")

SESSIONS = pa.schema(
    [
        ("session_id", pa.string()),
        ("region", pa.string()),
        ("country", pa.string()),
        ("map_id", pa.string()),
        ("start_time_utc", pa.timestamp("us", tz="UTC")),
        ("duration_s", pa.float64()),
        ("distance_m", pa.float64()),
        ("road_surface", pa.string()),
    ]
)

EGO_STATES = pa.schema(
    [
        ("session_id", pa.string()),
        ("state_index", pa.int32()),
        ("timestamp_s", pa.float64()),
        ("lat", pa.float64()),
        ("lon", pa.float64()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("heading", pa.float64()),
        ("speed_mps", pa.float64()),
        ("accel_mps2", pa.float64()),
        ("jerk_mps3", pa.float64()),
        ("road_type", pa.string()),
        ("map_id", pa.string()),
    ]
)

FRAMES = pa.schema(
    [
        ("session_id", pa.string()),
        ("state_index", pa.int32()),
        ("camera", pa.string()),
        ("path", pa.string()),
    ]
)

CAMERAS_TABLE = pa.schema(
    [
        ("camera", pa.string()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("fx", pa.float64()),
        ("fy", pa.float64()),
        ("cx", pa.float64()),
        ("cy", pa.float64()),
        ("x_m", pa.float64()),
        ("y_m", pa.float64()),
        ("z_m", pa.float64()),
        ("yaw_rad", pa.float64()),
        ("pitch_rad", pa.float64()),
        ("roll_rad", pa.float64()),
    ]
)

MAPS = pa.schema(
    [
        ("map_id", pa.string()),
        ("region", pa.string()),
        ("country", pa.string()),
        ("origin_lat", pa.float64()),
        ("origin_lon", pa.float64()),
    ]
)

LANE_ATTRIBUTES = pa.schema(
    [
        ("map_id", pa.string()),
        ("lane_id", pa.string()),
        ("road_type", pa.string()),
        ("speed_limit_mps", pa.float64()),
    ]
)

MANEUVERS = pa.schema(
    [
        ("session_id", pa.string()),
        ("kind", pa.string()),
        ("start_state", pa.int32()),
        ("end_state", pa.int32()),
        ("from_lane", pa.string()),
        ("to_lane", pa.string()),
        ("angle_deg", pa.float64()),
    ]
)

SESSIONS_FILE = "sessions.parquet"
EGO_STATES_FILE = "ego_states.parquet"
FRAMES_FILE = "frames.parquet"
CAMERAS_FILE = "cameras.parquet"
MAPS_FILE = "maps.parquet"

#: the optional groups of the format (docs/data-format.md): each is all present or all absent
CAMERA_GROUP = (FRAMES_FILE, "frames", CAMERAS_FILE)
MAP_GROUP = (MAPS_FILE, "maps")

#: table file name -> required schema
TABLES: dict[str, pa.Schema] = {
    SESSIONS_FILE: SESSIONS,
    EGO_STATES_FILE: EGO_STATES,
    FRAMES_FILE: FRAMES,
    CAMERAS_FILE: CAMERAS_TABLE,
    MAPS_FILE: MAPS,
}


def column_names(table: pa.Schema, without: Iterable[str] = ()) -> list[str]:
    """The contract's columns of ``table`` in their order, leaving out ``without``: what a reader asks for
    when it needs all but a few, so that the column names are written only here."""
    skip = set(without)
    return [name for name in table.names if name not in skip]
