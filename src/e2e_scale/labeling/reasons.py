"""Why a state is unlabelled: a few categories, each with one fixed text; the figure behind it (a score,
a distance, a duration) goes to its own column (``reason_value``), so the reasons group."""

from __future__ import annotations

NO_MAP = "no_map"
MAP_UNREADABLE = "map_unreadable"
EGO_NAN = "ego_nan"
SHORT_SESSION = "short_session"
NO_FUTURE = "no_future"
OFF_MAP = "off_map"
NO_LANE_NEAR = "no_lane_near"
NO_PATH = "no_path"
AMBIGUOUS = "ambiguous"
HEADING = "heading_disagrees"
UNUSABLE_LANE = "unusable_lane"
UNDECIDED = "turn_undecided"
NO_SNAPSHOT = "no_snapshot"
NO_STATE = "frame_without_state"
QUARANTINED = "quarantined"

#: each category's text (``reason``) and the unit of its value (``reason_value``)
TEXT = {
    NO_MAP: ("no map", ""),
    MAP_UNREADABLE: ("map file missing, unreadable or without lanes", ""),
    EGO_NAN: ("ego position is NaN", ""),
    SHORT_SESSION: ("session is shorter than the horizon", "session duration [s]"),
    NO_FUTURE: ("less than the horizon of future left in the session", "future left [s]"),
    OFF_MAP: ("ego off every lane", "distance outside the nearest lane's corridor [m]"),
    NO_LANE_NEAR: ("no lane near the ego heading its way", ""),
    NO_PATH: ("no anchor path explains the drive", "best score"),
    AMBIGUOUS: ("anchor paths disagree and the driven heading does not decide", "margin"),
    HEADING: ("the driven heading change disagrees with the map's turn", "difference [deg]"),
    UNUSABLE_LANE: ("an anchor lane is unusable (see map_problems)", ""),
    UNDECIDED: ("turn or bend undecided: the map crop cut the references that decide", "turn angle [deg]"),
    NO_SNAPSHOT: ("no snapshot covers the frame's future path", ""),
    NO_STATE: ("frame has no ego state", ""),
    QUARANTINED: ("session quarantined by validate", ""),
}


def text(category: str) -> str:
    return TEXT[category][0]
