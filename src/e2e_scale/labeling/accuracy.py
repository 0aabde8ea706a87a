"""The labeler against the synthetic generator's ground truth (``ground_truth/maneuvers.parquet``).

The truth a frame should get, under the paper's definitions: the next true maneuver whose position lies
within the distance the ego really drives over the horizon. A turn counts only when the generator took it
at a fork (``at_fork``: the lane before had several successors); a corner turn without a fork is lane
keeping, as the labeler (and the paper) defines it. A turn's position is where the ego passes the start of
the turn connector; a lane change's is where the generator's noise-free path switches lanes (the first
state whose ``lane_id`` is the target lane).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely

from e2e_scale.labeling.actions import ACTIONS, LANE_KEEP, LEFT, RIGHT, TURN, driven_distance
from e2e_scale.labeling.graph import LaneGraph

KIND_TO_ACTION = {"lane_change_left": LEFT, "lane_change_right": RIGHT, "turn_left": TURN, "turn_right": TURN}


def true_actions(graph: LaneGraph, ego: pd.DataFrame, maneuvers: pd.DataFrame) -> pd.DataFrame:
    """Global positions of one session's true maneuvers: action, position_m, angle_deg, span, at_fork."""
    x, y = ego["x"].to_numpy(float), ego["y"].to_numpy(float)
    d = driven_distance(x, y)
    lane_id = ego["lane_id"].to_numpy(object) if "lane_id" in ego else None
    line = shapely.LineString(np.column_stack([x, y])) if len(x) > 1 else None
    rows = []
    for m in maneuvers.itertuples(index=False):
        s0, s1 = int(m.start_state), int(m.end_state)
        action = KIND_TO_ACTION[m.kind]
        if action == TURN:
            conn = _connector(graph, m.from_lane, m.to_lane)
            if conn is None or line is None:
                pos = d[s0]
            else:
                sub = shapely.LineString(
                    np.column_stack([x[max(s0 - 30, 0) : s1 + 1], y[max(s0 - 30, 0) : s1 + 1]])
                )
                along = float(shapely.line_locate_point(sub, shapely.Point(graph.centers[conn][0])))
                seg = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.asarray(sub.coords), axis=0).T))])
                pos = float(np.interp(along, seg, d[max(s0 - 30, 0) : s1 + 1]))
        else:
            on = np.nonzero(lane_id[s0 : s1 + 1] == m.to_lane)[0] if lane_id is not None else []
            k = s0 + int(on[0]) if len(on) else (s0 + s1) // 2
            pos = 0.5 * (d[max(k - 1, 0)] + d[k])
        rows.append(
            {
                "action": action,
                "position_m": pos,
                "angle_deg": float(m.angle_deg),
                "span_lo": d[s0],
                "span_hi": d[s1],
                "at_fork": bool(getattr(m, "at_fork", True)),
            }
        )
    return pd.DataFrame(rows, columns=["action", "position_m", "angle_deg", "span_lo", "span_hi", "at_fork"])


def _connector(graph: LaneGraph, from_lane: str, to_lane: str) -> int | None:
    a, b = graph.index.get(from_lane), graph.index.get(to_lane)
    if a is None or b is None:
        return None
    for c in graph.successors[a]:
        if b in graph.successors[c]:
            return c
    return None


def expected_labels(frames: pd.DataFrame, truth: pd.DataFrame, near_m: float = 50.0) -> pd.DataFrame:
    """Per frame (driven_m, horizon_m): the true action, its distance and angle, and whether it is near.

    Near: within ``near_m`` of a true maneuver's span (corner turns included).
    """
    lo = frames["driven_m"].to_numpy(float)
    hi = lo + np.nan_to_num(frames["horizon_m"].to_numpy(float))
    counted = truth[(truth["action"] != TURN) | truth["at_fork"]].sort_values("position_m")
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
