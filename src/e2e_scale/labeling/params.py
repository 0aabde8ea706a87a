"""The labeler's action names and parameters: the ``label`` config section's schema node.

Kept free of heavy imports: :mod:`e2e_scale.config` uses :class:`LabelParams` as the type of the ``label``
section, so each default is written once, here.
"""

from __future__ import annotations

from dataclasses import dataclass

from e2e_scale.fields import setting

LANE_KEEP, LEFT, RIGHT, TURN = "lane_keep", "lane_change_left", "lane_change_right", "turn"
ACTIONS = (LANE_KEEP, LEFT, RIGHT, TURN)
UNDECIDED = "undecided"  # a detection, never a label: the map cannot tell a turn from a bend there


@dataclass  # not frozen: OmegaConf makes a frozen dataclass node read-only
class LabelParams:
    """Parameters of the labeler (paper §3.3 and appendix), each with its unit and help (the comments of the
    generated configs/section/label.yaml)."""

    horizon_s: float = setting(3.0, "s", "future an action must lie within: the model's 3 s horizon")
    alpha: float = setting(0.5, "weight 0-1", "match score s = alpha * s_IoU + (1 - alpha) * s_LI")
    window_m: float = setting(80.0, "m", "ego path each snapshot matches to anchor paths")
    snapshot_spacing_m: float = setting(20.0, "m", "distance between snapshot starts along the session")
    start_margin_m: float = setting(
        5.0, "m", "a snapshot does not vote on actions this close after its start"
    )
    end_margin_m: float = setting(
        15.0, "m", "... nor this close before its end, where branches still overlap"
    )
    start_radius_m: float = setting(
        2.5, "m", "every lane whose centre line passes this close to the ego starts paths"
    )
    max_heading_deg: float = setting(60.0, "deg", "... if its heading is within this of the ego's")
    off_lane_m: float = setting(3.5, "m", "a frame farther than this from every lane centre is off the map")
    max_lane_changes: int = setting(2, "count", "lateral moves per anchor path")
    max_paths: int = setting(64, "count", "anchor paths enumerated per snapshot")
    min_score: float = setting(0.5, "score 0-1", "a snapshot whose best score is lower is unmatched")
    min_margin: float = setting(
        0.1, "score 0-1", "... closer than this to a path saying otherwise, the driven heading decides"
    )
    heading_tolerance_deg: float = setting(
        45.0, "deg", "an anchor path or turn whose heading change departs more from the driven one is out"
    )
    junction_slack_m: float = setting(
        2.5, "m", "a junction lane's corridor: its half-width plus this (corner cutting, wide turns)"
    )
    turn_exit_m: float = setting(
        20.0, "m", "a lateral move this soon after a turning junction lane is part of the turn"
    )
    min_turn_deg: float = setting(30.0, "deg", "a fork successor turning more than this is a turn")
    tangent_m: float = setting(1.0, "m", "end tangents of a turn lanelet's local angle")
    vote_radius_m: float = setting(10.0, "m", "detections this close are one location and vote together")
    vote_share: float = setting(
        0.5, "fraction", "an action needs more than this share of the snapshots that saw its place"
    )
    point_spacing_m: float = setting(1.0, "m", "ego path points are subsampled to at least this spacing")
