"""Checks of a log folder against the contract in docs/data-format.md, one module per table checked.

Every check returns :class:`Defect` records instead of raising, so one run reports every problem in a
folder (see :mod:`.defects`); :mod:`.folder` runs them over a whole folder or one part of it and decides
what the defects cost (structural: the folder is unusable; with a session or map: those sessions are
quarantined); information records (a pose-only log, no maps, lane references dropped from a map crop) cost
nothing. The validate stage and the tests use the names below.
"""

from e2e_scale.logs.checks.cameras import check_cameras
from e2e_scale.logs.checks.defects import (
    CHECK_DESCRIPTIONS,
    INFO_DESCRIPTIONS,
    STRUCTURAL_CHECKS,
    Defect,
    defects_frame,
)
from e2e_scale.logs.checks.ego import EgoCheck, check_ego, check_ego_states
from e2e_scale.logs.checks.folder import (
    FolderReport,
    FolderScan,
    PartReport,
    PartTask,
    check_folder,
    check_part,
    merge_parts,
    part_task,
    scan_folder,
)
from e2e_scale.logs.checks.frames import check_frame_files, check_frame_index
from e2e_scale.logs.checks.lanes import check_lane_geometry
from e2e_scale.logs.checks.maps import (
    LaneLimits,
    LaneRefs,
    MapFileCheck,
    check_lanes,
    check_map_file,
    check_map_table,
)
from e2e_scale.logs.checks.motion import EgoLimits
from e2e_scale.logs.checks.quarantine import quarantine
from e2e_scale.logs.checks.sessions import check_sessions
from e2e_scale.logs.checks.tables import check_columns, open_table, read_session_rows, read_with_provenance
from e2e_scale.logs.schema import CAMERAS_FILE, EGO_STATES_FILE, FRAMES_FILE, MAPS_FILE, SESSIONS_FILE

__all__ = [
    "CAMERAS_FILE",
    "CHECK_DESCRIPTIONS",
    "EGO_STATES_FILE",
    "FRAMES_FILE",
    "INFO_DESCRIPTIONS",
    "MAPS_FILE",
    "SESSIONS_FILE",
    "STRUCTURAL_CHECKS",
    "Defect",
    "EgoCheck",
    "EgoLimits",
    "FolderReport",
    "FolderScan",
    "LaneLimits",
    "LaneRefs",
    "MapFileCheck",
    "PartReport",
    "PartTask",
    "check_cameras",
    "check_columns",
    "check_ego",
    "check_ego_states",
    "check_folder",
    "check_frame_files",
    "check_frame_index",
    "check_lane_geometry",
    "check_lanes",
    "check_map_file",
    "check_map_table",
    "check_part",
    "check_sessions",
    "defects_frame",
    "merge_parts",
    "open_table",
    "part_task",
    "quarantine",
    "read_session_rows",
    "read_with_provenance",
    "scan_folder",
]
