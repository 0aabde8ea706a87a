"""The labeler against the synthetic generator's ground truth (``ground_truth/maneuvers.parquet``).

The truth a frame should get: the next true maneuver whose position lies within the distance the ego really
drives over the horizon. A turn counts when the generator took it at a fork (``at_fork``: the lane before
had several successors; the paper's definition) or at a junction (``at_junction``: the lane it turns into is
also entered from another approach, a node of three or more roads, such as the stem of a T whose lanes each
turn one way only: a single-successor junction turn); a corner of a street grid (two roads, no
fork) is a bend, lane keeping. ``junction_turns=False`` gives the paper's fork-only truth.
A turn's position is where the ego passes the start of
the turn connector; a lane change's is where the ego's path crosses from the generator's ``from_lane`` into
its ``to_lane`` within the maneuver's span (equidistant from both centre lines, the lane boundary).

The generator's own lane switch (``lane_id`` turns to the target lane halfway through its smooth blend) is
on its noise-free path; the driver's lateral noise (0.15 m, smooth over tens of metres) moves where the
driven path really crosses by metres on a 60-120 m lane change, and only the driven path is observable.
``intended_m`` keeps the noise-free middle (the middle of the span) to measure that gap.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely

from e2e_scale.labeling.geometry import driven_distance
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import ACTIONS, LANE_KEEP, LEFT, RIGHT, TURN

KIND_TO_ACTION = {"lane_change_left": LEFT, "lane_change_right": RIGHT, "turn_left": TURN, "turn_right": TURN}


def true_actions(graph: LaneGraph, ego: pd.DataFrame, maneuvers: pd.DataFrame) -> pd.DataFrame:
    """Global positions of one session's true maneuvers: action, position_m, angle_deg, span, at_fork."""
    x, y = ego["x"].to_numpy(float), ego["y"].to_numpy(float)
    d = driven_distance(x, y, ego["timestamp_s"].to_numpy(float) if "timestamp_s" in ego else None)
    lane_id = ego["lane_id"].to_numpy(object) if "lane_id" in ego else None
    line = shapely.LineString(np.column_stack([x, y])) if len(x) > 1 else None
    rows = []
    for m in maneuvers.itertuples(index=False):
        s0, s1 = int(m.start_state), int(m.end_state)
        action = KIND_TO_ACTION[m.kind]
        at_junction = False
        if action == TURN:
            conn = _connector(graph, m.from_lane, m.to_lane)
            to = graph.index.get(m.to_lane)
            at_junction = to is not None and len(graph.predecessors[to]) > 1
            if conn is None or line is None:
                pos = d[s0]
            else:
                sub = shapely.LineString(
                    np.column_stack([x[max(s0 - 30, 0) : s1 + 1], y[max(s0 - 30, 0) : s1 + 1]])
                )
                along = float(shapely.line_locate_point(sub, shapely.Point(graph.centers[conn][0])))
                seg = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.asarray(sub.coords), axis=0).T))])
                pos = float(np.interp(along, seg, d[max(s0 - 30, 0) : s1 + 1]))
            intended = pos
        else:
            # the span's ends are the first states at or after the blend's ends: each half a step late
            intended = 0.25 * (d[max(s0 - 1, 0)] + d[s0] + d[max(s1 - 1, 0)] + d[s1])
            pos = _crossing(graph, x, y, d, s0, s1, m.from_lane, m.to_lane, intended)
            if pos is None:
                on = np.nonzero(lane_id[s0 : s1 + 1] == m.to_lane)[0] if lane_id is not None else []
                k = s0 + int(on[0]) if len(on) else (s0 + s1) // 2
                pos = 0.5 * (d[max(k - 1, 0)] + d[k])
        rows.append(
            {
                "action": action,
                "position_m": pos,
                "angle_deg": float(m.angle_deg),
                "intended_m": intended,
                "span_lo": d[s0],
                "span_hi": d[s1],
                "at_fork": bool(getattr(m, "at_fork", True)),
                "at_junction": at_junction,
            }
        )
    cols = ["action", "position_m", "angle_deg", "intended_m", "span_lo", "span_hi", "at_fork", "at_junction"]
    return pd.DataFrame(rows, columns=cols)


def _crossing(
    graph: LaneGraph,
    x: np.ndarray,
    y: np.ndarray,
    d: np.ndarray,
    s0: int,
    s1: int,
    from_lane: str,
    to_lane: str,
    near: float,
) -> float | None:
    """Where the driven path (states s0..s1) gets closer to ``to_lane``'s centre than ``from_lane``'s."""
    a, b = graph.index.get(from_lane), graph.index.get(to_lane)
    if a is None or b is None or s1 <= s0:
        return None
    pts = shapely.points(np.column_stack([x[s0 : s1 + 1], y[s0 : s1 + 1]]))
    f = shapely.distance(graph.lines[a], pts) - shapely.distance(graph.lines[b], pts)
    k = np.flatnonzero((f[:-1] <= 0) & (f[1:] > 0))
    if not len(k):
        return None
    s = d[s0 : s1 + 1]
    cross = s[k] + -f[k] / (f[k + 1] - f[k]) * (s[k + 1] - s[k])
    return float(cross[np.argmin(np.abs(cross - near))])


def _connector(graph: LaneGraph, from_lane: str, to_lane: str) -> int | None:
    a, b = graph.index.get(from_lane), graph.index.get(to_lane)
    if a is None or b is None:
        return None
    for c in graph.successors[a]:
        if b in graph.successors[c]:
            return c
    return None


def counted_maneuvers(truth: pd.DataFrame, junction_turns: bool = True) -> pd.DataFrame:
    """The true maneuvers a label should show: lane changes, turns at forks, and (``junction_turns``)
    turns at junctions."""
    keep = (truth["action"] != TURN) | truth["at_fork"]
    if junction_turns:
        keep |= truth["at_junction"]
    return truth[keep]


def expected_labels(
    frames: pd.DataFrame, truth: pd.DataFrame, near_m: float = 50.0, junction_turns: bool = True
) -> pd.DataFrame:
    """Per frame (driven_m, horizon_m): the true action, its distance and angle, and whether it is near.

    Near: within ``near_m`` of a true maneuver's span (corner turns included).
    """
    lo = frames["driven_m"].to_numpy(float)
    hi = lo + np.nan_to_num(frames["horizon_m"].to_numpy(float))
    counted = counted_maneuvers(truth, junction_turns).sort_values("position_m")
    pos = counted["position_m"].to_numpy(float)
    j = np.searchsorted(pos, lo, side="left")
    has = (j < len(pos)) & (pos[np.minimum(j, len(pos) - 1)] <= hi) if len(pos) else np.zeros(len(lo), bool)
    jj = np.minimum(j, max(len(pos) - 1, 0))
    out = pd.DataFrame(
        {
            "true_action": np.where(
                has, counted["action"].to_numpy(object)[jj] if len(pos) else LANE_KEEP, LANE_KEEP
            ),
            "true_distance_m": np.where(has, pos[jj] - lo if len(pos) else np.nan, np.nan),
            "true_angle_deg": np.where(
                has, counted["angle_deg"].to_numpy(float)[jj] if len(pos) else np.nan, np.nan
            ),
        }
    )
    near = np.zeros(len(lo), bool)
    for a, b in zip(truth["span_lo"], truth["span_hi"], strict=True):
        near |= (lo <= b + near_m) & (hi >= a - near_m)
    out["near"] = near
    return out


def confusion(true: pd.Series, pred: pd.Series) -> pd.DataFrame:
    """Confusion matrix: rows true action, columns labelled action (frame counts)."""
    return pd.crosstab(
        pd.Categorical(true, categories=ACTIONS), pd.Categorical(pred, categories=ACTIONS), dropna=False
    ).rename_axis(index="true", columns="labelled")


def action_errors(
    truth: pd.DataFrame, voted: pd.DataFrame, radius_m: float = 20.0, junction_turns: bool = True
) -> pd.DataFrame:
    """Per true lane change and fork turn, the voted action of its type nearest to it (within ``radius_m``):
    ``error_m`` (voted against true position), ``intended_error_m`` (against the generator's noise-free
    middle of the move); NaN where none was voted near it."""
    rows = []
    for t in counted_maneuvers(truth, junction_turns).itertuples(index=False):
        cand = voted.loc[voted["action"] == t.action, "position_m"].to_numpy(float)
        near = cand[np.abs(cand - t.position_m) <= radius_m]
        best = near[np.argmin(np.abs(near - t.position_m))] if len(near) else np.nan
        rows.append(
            {
                "action": t.action,
                "position_m": t.position_m,
                "error_m": best - t.position_m,
                "intended_error_m": best - t.intended_m,
            }
        )
    return pd.DataFrame(rows, columns=["action", "position_m", "error_m", "intended_error_m"])
