"""The labeler's action names and parameters: the ``label`` config section's schema node.

Kept free of heavy imports: :mod:`e2e_scale.config` uses :class:`LabelParams` as the type of the ``label``
section, so each default is written once, here.
"""

from __future__ import annotations

from dataclasses import dataclass

LANE_KEEP, LEFT, RIGHT, TURN = "lane_keep", "lane_change_left", "lane_change_right", "turn"
ACTIONS = (LANE_KEEP, LEFT, RIGHT, TURN)
UNDECIDED = "undecided"  # a detection, never a label: the map cannot tell a turn from a bend there


@dataclass  # not frozen: OmegaConf makes a frozen dataclass node read-only
class LabelParams:
    """Parameters of the labeler (paper §3.3 and appendix); the YAML comments in configs/section/label.yaml
    give each one's unit."""

    horizon_s: float = 3.0  # future the action must lie within (the model's horizon) [s]
    alpha: float = 0.5  # weight of s_IoU against s_LI in the match score
    window_m: float = 80.0  # length of each snapshot's ego path [m]
    snapshot_spacing_m: float = 20.0  # distance between snapshot starts [m]
    start_margin_m: float = 5.0  # a snapshot does not vote on actions this close after its start [m]
    end_margin_m: float = 15.0  # ... nor this close before its end (branches still overlap) [m]
    start_radius_m: float = 2.5  # lanes whose centre line passes this close to the ego start a path [m]
    max_heading_deg: float = 60.0  # ... and whose heading is within this of the ego's [deg]
    off_lane_m: float = 3.5  # a frame farther than this from every lane centre is off the map [m]
    max_lane_changes: int = 2  # lateral moves per anchor path
    max_paths: int = 64  # anchor paths enumerated per snapshot
    min_score: float = 0.5  # a best match below this score leaves the snapshot unmatched
    min_margin: float = 0.1  # ... closer than this to a path saying otherwise, the heading decides
    heading_tolerance_deg: float = (
        45.0  # a path whose heading change departs more from the driven one is out [deg]
    )
    junction_slack_m: float = 2.5  # a junction lane's corridor: its half-width plus this [m]
    turn_exit_m: float = (
        20.0  # a lateral move this soon after a turning junction lane is part of the turn [m]
    )
    min_turn_deg: float = 30.0  # smallest heading change of a fork successor that is a turn [deg]
    tangent_m: float = 1.0  # length of the end tangents of a turn's local angle [m]
    vote_radius_m: float = 10.0  # detections this close (same location) vote together [m]
    vote_share: float = 0.5  # an action needs more than this share of the snapshots that saw its place
    point_spacing_m: float = 1.0  # ego path points are subsampled to at least this spacing [m]
