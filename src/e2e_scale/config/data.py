"""The data stages' config sections: world, import, frames, validate, split, ladder, label."""

from __future__ import annotations

from dataclasses import dataclass

from e2e_scale.fields import setting
from e2e_scale.labeling.params import LabelParams


@dataclass
class PathsConfig:
    root: str = setting(
        "${oc.env:E2E_SCALE_ROOT,outputs}", "folder", "artifact root; E2E_SCALE_ROOT overrides the default"
    )


@dataclass
class WorldConfig:
    seed: int = setting(0, "", "random seed: the same seed gives the same world, byte for byte in tables")
    hours: float = setting(18.0, "h", "total driving time to simulate")
    regions: int = setting(24, "", "number of regions (cities), at most the catalogue's 24, in 14 countries")
    hub_regions: int = setting(
        3, "", "regions whose central district is driven heavily: the large session clusters"
    )
    hub_share: float = setting(0.45, "fraction", "share of urban driving time spent in the hub districts")
    session_min_minutes: float = setting(3.0, "min", "shortest session")
    session_max_minutes: float = setting(9.0, "min", "longest session")
    state_rate_hz: float = setting(10.0, "Hz", "ego state rate")
    year: int = setting(2024, "", "calendar year of the session start times")
    road_type_mix: dict[str, float] = setting(
        {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        "fraction",
        "target share of driving time per road type, the paper's",
    )
    daylight_mix: dict[str, float] = setting(
        {"day": 0.84, "night": 0.09, "twilight": 0.07},
        "fraction",
        "target share of driving time by solar elevation class",
        keys={
            "day": "sun above the horizon",
            "night": "sun below -6 deg",
            "twilight": "sun between -6 and 0 deg (civil twilight)",
        },
    )
    surface_mix: dict[str, float] = setting(
        {"dry": 0.70, "wet": 0.25, "snow": 0.05},
        "fraction",
        "target share of sessions by road surface",
        keys={"snow": "snow or ice"},
    )
    turn_probability: float = setting(
        0.45, "probability", "chance of turning at an intersection that allows a turn"
    )
    lane_changes_per_km: float = setting(
        0.8, "1/km", "lane-change rate where a same-direction neighbour lane exists"
    )
    lateral_noise_m: float = setting(
        0.15, "m", "std of the driver's smooth lateral offset from the lane centre"
    )
    speed_noise: float = setting(0.06, "fraction", "std of the driver's smooth relative speed variation")
    ring_scale: float = setting(
        1.0, "factor", "size of the motorway and rural ring roads (1: 9-16 km and 6-10 km round)"
    )
    hub_grid_nodes: int = setting(7, "count", "nodes per side of a hub region's central street grid")


@dataclass
class CameraConfig:
    names: list[str] = setting(["front", "left", "right"], "", "cameras rendered, in this order")
    width: int = setting(128, "px", "image width; the paper used 734")
    height: int = setting(48, "px", "image height; the paper used 270")
    hfov_deg: float = setting(100.0, "deg", "horizontal field of view of each (wide-angle) camera")
    side_yaw_deg: float = setting(70.0, "deg", "yaw of the left/right cameras from straight ahead")
    mount_height_m: float = setting(1.5, "m", "camera height above the road")
    mount_forward_m: float = setting(1.0, "m", "camera position ahead of the ego reference point")
    stride: int = setting(50, "states", "keep every n-th 10 Hz ego state as a camera frame")
    jpeg_quality: int = setting(90, "0-100", "JPEG quality of written frames")


@dataclass
class GenerateConfig:
    workers: int = setting(2, "processes", "worker processes for map building, driving and rendering")
    contact_sheet_frames: int = setting(
        12, "frames", "sample front frames on the contact sheet (paper Figure 2)"
    )
    contact_sheet_width: int = setting(367, "px", "width of each contact-sheet frame")
    recovery: bool = setting(
        False, "", "add recovery clips: drives that start off the lane centre and steer back"
    )
    recovery_share: float = setting(0.1, "fraction", "recovery clips' share of the world's frame states")
    recovery_clip_s: float = setting(8.0, "s", "length of a recovery clip")
    recovery_offset_m: float = setting(
        1.0, "m", "largest lateral offset at a clip's start (drawn in 30-100 %, either side)"
    )
    recovery_heading_deg: float = setting(4.0, "deg", "largest heading error at a clip's start (either side)")
    recovery_settle_s: float = setting(3.0, "s", "time a clip takes back to the lane centre")
    recovery_stride: int = setting(5, "states", "a frame every n-th state in recovery clips")


@dataclass
class ImporterConfig:
    workers: int = setting(
        2, "processes", "processes converting units (files, scenarios, logs); does not change the output"
    )
    link_frames: bool = setting(
        True, "-", "hard-link source JPEGs into frames/ where the file system allows (false: copy)"
    )
    on_error: str = setting(
        "fail",
        "-",
        "fail | skip: a corrupt, truncated or unreadable unit stops the import, or is quarantined "
        "(counted by reason in the manifest, listed in quarantined.json) and the rest imported",
    )


@dataclass
class FramesConfig:
    """How camera frames are stored (``frames=files|shards``, logs/framestore.py)."""

    layout: str = "files"
    shard_mb: float = 1024.0


@dataclass
class ConvertFramesConfig:
    to: str | None = setting(
        None, "-", "files | shards: the study reads the log folder converted to this layout; null: as written"
    )
    workers: int = setting(
        2,
        "processes",
        "processes converting sessions, each writing its own shards; does not change the frames",
    )


@dataclass
class ValidateConfig:
    max_speed_mps: float = setting(
        90.0, "m/s", "fastest plausible vehicle speed; faster consecutive fixes are jumps"
    )
    max_jump_slack_m: float = setting(
        5.0, "m", "position noise allowed on top of max speed between two fixes"
    )
    decode_frames: bool = setting(True, "", "decode every JPEG (false: only check that each file exists)")
    workers: int = setting(
        2, "processes", "processes checking maps and sessions in parallel (does not change the output)"
    )
    nominal_rate_hz: float = setting(
        10.0, "Hz", "the format's ego-state rate; a session measured off it is quarantined"
    )
    rate_tolerance: float = setting(
        0.05, "fraction", "allowed relative deviation of a session's measured rate (1 / median step)"
    )
    max_position_error_m: float = setting(
        5.0, "m", "lat/lon on the frame's tangent plane against x/y, at the frame origin"
    )
    position_error_share: float = setting(
        0.05, "m/m", "more allowed per metre from the origin (a UTM map frame's grid turn and scale)"
    )
    max_successor_gap_m: float = setting(2.0, "m", "a lane's end to the start of each successor")
    max_neighbour_angle_deg: float = setting(
        90.0, "deg", "direction difference of a lane and its left/right neighbour (oncoming: ~180)"
    )


def _paper_odd_targets() -> dict[str, dict[str, float]]:
    """The paper's ODD target mix (§3.2), shares of driving time."""
    return {
        "road_type": {"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        "daylight": {"day": 0.84, "night": 0.09, "twilight": 0.07},
        "surface": {"dry": 0.70, "wet": 0.25, "snow": 0.05},
    }


@dataclass
class SplitConfig:
    resolution: int = setting(
        11, "level", "H3 resolution of the geofence cells; 11: 24.91 m edge, the paper's"
    )
    max_gap_m: float = setting(
        5.0, "m", "consecutive fixes further apart get points interpolated this densely"
    )
    buffer_rings: int = setting(
        0, "rings", "also keep splits this many cell rings apart (0: no shared cell only)"
    )
    ratios: dict[str, float] = setting(
        {"train": 0.96, "val": 0.02, "test": 0.02},
        "fraction",
        "share of driving hours per split; must sum to 1",
    )
    odd_targets: dict[str, dict[str, float]] = setting(
        unit="fraction of driving time",
        help="target ODD mix of every split, the paper's",
        factory=_paper_odd_targets,
        keys={"daylight": "solar elevation class", "surface": "road surface; snow means snow or ice"},
        note='speed: 10 km/h bins of the ego speed ("0-10" ... "120-130", "130+") [fraction]. The paper '
        "balances speed too (§3.2) but prints no target, so when this key is left out the target is "
        "the pool's own speed mix (all usable sessions for the split, the train pool for the ladder); "
        "give shares per bin here to impose one.",
    )
    odd_weight: float = setting(
        1.0, "factor", "weight of the mean ODD TV distance against the relative hour error"
    )
    pool_share: float = setting(
        0.5, "fraction", "each step draws a cluster from this smallest share of the remaining"
    )
    oversize: float = setting(
        0.5, "fraction", "a cluster above (1 + this) x a split's target hours never goes there"
    )
    restarts: int = setting(100, "count", "randomised allocation passes; the best objective wins (~450/s)")
    seed: int = setting(0, "", "random seed of the allocation passes")
    workers: int = setting(
        2, "processes", "processes converting lat/lon to cells (does not change the output)"
    )
    map_stride: int = setting(20, "states", "plot every n-th fix on the map figure")
    share_tolerance: float = setting(
        0.5,
        "fraction",
        "a split short of its target share by more than this of it stops the split (unless allow_degenerate)",
    )
    allow_degenerate: bool = setting(
        False,
        "bool",
        "publish a split whose largest cluster outgrows the train share or whose splits miss their "
        "targets, with a WARNING",
    )
    cut_giant: bool = setting(
        False,
        "bool",
        "a cluster above the train share (one city's fleet): drop the states inside its busiest cells "
        "until it fits; they join no split, the hours lost are stated (docs/importers.md)",
    )
    cut_max_loss: float = setting(
        0.25,
        "fraction",
        "split.cut_giant gives up where the dropped cells would hold more than this share of all hours",
    )


@dataclass
class CuratedRungConfig:
    scenario: str = setting("turning", "name", "action type the rung's clusters are richest in")
    rung: str = setting("4h", "name", "natural rung whose hours the curated rung matches")


@dataclass
class LadderConfig:
    min_hours: float = setting(16.0, "h", "smallest training split")
    max_hours: float = setting(8192.0, "h", "largest training split; max/min must be a power of two")
    granularity: str = setting(
        "cluster",
        "",
        "cluster: whole session clusters, the paper's growth (split.pool_share, odd_weight, oversize) "
        "| segment: contiguous pieces of sessions | session: whole sessions",
    )
    segment_minutes: float = setting(
        5.0, "min", "segment length when granularity=segment (last piece of a session shorter)"
    )
    candidates: int = setting(
        64, "count", "segment/session: units compared for ODD fit at each selection step"
    )
    restarts: int = setting(20, "count", "cluster: randomised growth passes; the best sum of rung fits wins")
    seed: int = setting(0, "", "random seed of the selection order / growth passes")
    tolerance: float = setting(
        0.01,
        "fraction",
        "relative gap between a rung's hours and its size: segment/session fail beyond it; cluster "
        "holds it where clusters allow and states the achieved size otherwise",
    )
    curated: list[CuratedRungConfig] = setting(
        [],
        "list",
        "extra rungs of whole train clusters richest in an action, each [{scenario: turning, rung: 4h}]: "
        "publishes rung 4h-turning of the 4h rung's hours (plan-data's held-out test; "
        "dataset.name=4h-turning adds its own)",
    )


@dataclass
class DatasetConfig:
    name: str | None = None
    hours: float | None = None


@dataclass
class LabelConfig(LabelParams):
    """The label section: the labeler's own parameters (their defaults live in LabelParams) plus the
    stage's keys (turn-angle quality check, processes)."""

    turn_angle_tolerance_deg: float = setting(10.0, "deg", "local and global turn angles within this match")
    turn_angle_bin_deg: float = setting(15.0, "deg", "angle bins of the turn-alignment table and figure")
    state_rate_hz: float = setting(
        10.0, "Hz", "ego states labelled per second of session, besides every camera frame's state"
    )
    heading_check_window_m: float = setting(
        30.0, "m", "map-free check: heading changes measured over this much driving"
    )
    heading_check_large_deg: float = setting(
        45.0, "deg", "... a change this large is a heading event a turn label should see"
    )
    heading_check_small_deg: float = setting(
        15.0, "deg", "... a labelled turn changing the heading less than this is suspect"
    )
    graph_cache: bool = setting(
        True, "bool", "keep each map's lane graph under <paths.root>/cache/lane_graphs by file hash"
    )
    workers: int = setting(
        2, "processes", "processes labelling maps in parallel (does not change the output)"
    )
