"""Action labels of one session: snapshots matched to anchor paths, actions voted in the global frame.

The session's driven distance from its start is the global frame. Snapshots start every
``snapshot_spacing_m`` along it and look ``window_m`` ahead; each matches the ego's real path there to the
best anchor path (see :mod:`e2e_scale.labeling.dmap`) and reports the actions along it at their global
positions: a **turn** where the sequence enters a successor at a fork (a lane with several successors)
whose heading departs from straight by more than ``min_turn_deg``; a **lane change** where it takes a
lateral edge, placed where the ego becomes closer to the new lane's centre than to the old one. Several
snapshots see each location, so a majority vote keeps one action per location. A frame then gets the next
voted action within the distance the ego really drives over the horizon; frames with none keep the lane.
Snapshots are shared by every frame they cover, so dense frames (10 Hz) cost little more than sparse ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely
from scipy.optimize import least_squares

from e2e_scale.labeling import dmap
from e2e_scale.labeling.graph import LaneGraph, wrap

LANE_KEEP, LEFT, RIGHT, TURN = "lane_keep", "lane_change_left", "lane_change_right", "turn"
ACTIONS = (LANE_KEEP, LEFT, RIGHT, TURN)


@dataclass(frozen=True)
class LabelParams:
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
    top_k: int = 4  # best-aligned paths scored with the shapely IoU
    min_score: float = 0.6  # a best match below this score leaves the snapshot unmatched
    min_turn_deg: float = 30.0  # smallest heading change of a fork successor that is a turn [deg]
    tangent_m: float = 1.0  # length of the end tangents of a turn's local angle [m]
    vote_radius_m: float = 10.0  # detections this close (same location) vote together [m]
    vote_share: float = 0.5  # an action needs more than this share of the snapshots that saw its place
    point_spacing_m: float = 1.0  # ego path points are subsampled to at least this spacing [m]


def _fit_heading(points: np.ndarray) -> float:
    """Heading of the line through points (first to last point: a chord) [rad]."""
    d = points[-1] - points[0]
    return float(np.arctan2(d[1], d[0]))


def local_turn_angle(graph: LaneGraph, lane: int, tangent_m: float) -> float:
    """Signed heading change across a lane between its entry and exit tangents (left positive) [deg]."""
    c, arc = graph.centers[lane], graph.arcs[lane]
    if len(c) < 2:
        return 0.0
    head = c[arc <= min(tangent_m, arc[-1]) + 1e-9]
    tail = c[arc >= max(arc[-1] - tangent_m, 0.0) - 1e-9]
    head = head if len(head) >= 2 else c[:2]
    tail = tail if len(tail) >= 2 else c[-2:]
    return float(np.degrees(wrap(_fit_heading(tail) - _fit_heading(head))))


def global_turn_angle(graph: LaneGraph, before: int, after: int) -> float:
    """Signed heading change between the chords of the whole lanelets before and after a turn [deg]."""
    return float(np.degrees(wrap(_fit_heading(graph.centers[after]) - _fit_heading(graph.centers[before]))))


def driven_distance(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance driven from the session start at each state [m]: the global frame of actions."""
    step = np.hypot(np.diff(x), np.diff(y))
    return np.concatenate([[0.0], np.cumsum(np.nan_to_num(step))])


@dataclass
class Snapshot:
    lo: float  # global distance of the first ego point [m]
    hi: float  # ... of the last
    core: tuple[float, float]  # where its detections count and it is counted as a voter
    score: float = np.nan
    reason: str = ""  # why it is unmatched ("" when matched)
    sequence: str = ""
    pieces: list | None = None  # (lane id, global from, global to)


def _sequence_string(graph: LaneGraph, path: dmap.AnchorPath, used: int) -> str:
    parts = []
    for j in range(used + 1):
        sep = {"start": "", "next": "/", "left": "<", "right": ">"}[path.kinds[j]]
        parts.append(sep + graph.ids[path.lanes[j]])
    return "".join(parts)


def snapshot_actions(
    graph: LaneGraph, ego: np.ndarray, e: np.ndarray, best: dmap.Match, p: LabelParams
) -> list[dict]:
    """Actions along the best anchor path of one snapshot, at global positions ``e`` of its points."""
    path, assign = best.path, best.assign
    used = int(assign[-1])
    out = []
    ego_line = None
    for j in range(1, used + 1):
        kind, lane, prev = path.kinds[j], path.lanes[j], path.lanes[j - 1]
        if kind in (dmap.LEFT, dmap.RIGHT):
            on_new = np.nonzero(assign >= j)[0]
            if not len(on_new) or on_new[0] == 0:
                continue
            k = int(on_new[0])
            f0 = best.dist[j - 1, k - 1] - best.dist[j, k - 1]
            f1 = best.dist[j - 1, k] - best.dist[j, k]
            t = float(np.clip(-f0 / (f1 - f0), 0.0, 1.0)) if f1 != f0 else 0.5
            pos = e[k - 1] + t * (e[k] - e[k - 1])
            action = LEFT if kind == dmap.LEFT else RIGHT
            out.append(
                dict(action=action, position_m=pos, angle_deg=0.0, from_lane=prev, lane=lane, after=-1)
            )
        elif kind == dmap.NEXT and len(graph.successors[prev]) > 1:
            angle = local_turn_angle(graph, lane, p.tangent_m)
            if abs(angle) <= p.min_turn_deg:
                continue
            if ego_line is None:
                ego_line = shapely.LineString(ego)
            start = shapely.Point(graph.centers[lane][0])
            along = float(shapely.line_locate_point(ego_line, start))
            seg = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ego, axis=0).T))])
            pos = float(np.interp(along, seg, e))
            after = path.lanes[j + 1] if j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT else -1
            if after < 0 and graph.successors[lane]:
                after = graph.successors[lane][0]
            out.append(
                dict(action=TURN, position_m=pos, angle_deg=angle, from_lane=prev, lane=lane, after=after)
            )
    return out


def _vote(detections: list[dict], snapshots: list[Snapshot], p: LabelParams) -> pd.DataFrame:
    """One action per location: detections within ``vote_radius_m`` vote; more than half must agree."""
    cols = ["action", "position_m", "angle_deg", "votes", "voters", "from_lane", "lane", "after"]
    if not detections:
        return pd.DataFrame(columns=cols)
    det = pd.DataFrame(detections).sort_values("position_m", kind="stable").reset_index(drop=True)
    pos = det["position_m"].to_numpy()
    cluster = np.concatenate([[0], np.cumsum(np.diff(pos) > p.vote_radius_m)])
    matched = [s for s in snapshots if not s.reason]
    core_lo = np.array([s.core[0] for s in matched])
    core_hi = np.array([s.core[1] for s in matched])
    rows = []
    for _c, group in det.groupby(cluster, sort=True):
        votes = group.groupby("action")["snapshot"].nunique()
        winner = votes.idxmax()
        where = float(group.loc[group["action"] == winner, "position_m"].median())
        voters = int(((core_lo <= where) & (core_hi >= where)).sum())
        if votes[winner] <= p.vote_share * max(voters, 1):
            continue
        g = group[group["action"] == winner]
        first = g.iloc[(g["position_m"] - where).abs().argmin()]
        rows.append(
            {
                "action": winner,
                "position_m": where,
                "angle_deg": float(g["angle_deg"].median()),
                "votes": int(votes[winner]),
                "voters": voters,
                "from_lane": int(first["from_lane"]),
                "lane": int(first["lane"]),
                "after": int(first["after"]),
            }
        )
    return pd.DataFrame(rows, columns=cols)


def refine_lane_change(
    graph: LaneGraph, x: np.ndarray, y: np.ndarray, d: np.ndarray, pos: float, a: int, b: int, reach_m: float
) -> float:
    """The middle of a lane change from lane ``a`` to ``b``: halfway between 25 % and 75 % of the move.

    The progress ``q = d_a / (d_a + d_b)`` (0 on the old centre line, 1 on the new) crosses 0.25 and 0.75
    at points a slow drift of the ego off its lane centre shifts equally and oppositely, so their middle
    is steadier than the single point where ``q`` crosses 0.5. Falls back to ``pos`` when the move is not
    seen whole within ``reach_m``.
    """
    lo, hi = np.searchsorted(d, [pos - reach_m, pos + reach_m])
    hi = min(hi, len(d) - 1)
    if hi - lo < 3:
        return pos
    pts = shapely.points(np.column_stack([x[lo : hi + 1], y[lo : hi + 1]]))
    da, db = shapely.distance(graph.lines[a], pts), shapely.distance(graph.lines[b], pts)
    q = da / np.maximum(da + db, 1e-9)
    s = d[lo : hi + 1]
    k = int(np.clip(np.searchsorted(s, pos), 1, len(s) - 1))

    def crossing(level: float, forward: bool) -> float | None:
        rng = range(k, len(s)) if forward else range(k, 0, -1)
        for i in rng:
            i0, i1 = (i - 1, i)
            if q[i0] < level <= q[i1]:  # q rises through the level (the move goes on)
                return float(s[i0] + (level - q[i0]) / (q[i1] - q[i0]) * (s[i1] - s[i0]))
        return None

    q25, q75 = crossing(0.25, False), crossing(0.75, True)
    if q25 is None or q75 is None or not q25 <= pos <= q75:
        return pos
    mid, width = 0.5 * (q25 + q75), q75 - q25
    # a symmetric S-curve with a free offset fitted over the whole move: a constant or linear drift of the
    # ego off its lane centre moves neither its middle (the S-curve's slope is even about it)
    on_both = (
        (shapely.line_locate_point(graph.lines[a], pts) > 0.5)
        & (shapely.line_locate_point(graph.lines[a], pts) < graph.lengths[a] - 0.5)
        & (shapely.line_locate_point(graph.lines[b], pts) > 0.5)
        & (shapely.line_locate_point(graph.lines[b], pts) < graph.lengths[b] - 0.5)
    )
    sel = on_both & (np.abs(s - mid) <= 2.0 * width)
    if sel.sum() < 6:
        return mid

    def residual(theta: np.ndarray) -> np.ndarray:
        m, length, c = theta
        u = np.clip((s[sel] - m) / max(abs(length), 1e-3) + 0.5, 0.0, 1.0)
        return c + u * u * (3 - 2 * u) - q[sel]

    fit = least_squares(residual, x0=[mid, width / 0.348, 0.0], x_scale=[width, width, 0.1])
    m = float(fit.x[0])
    return m if fit.success and abs(m - mid) <= width else mid


def _subsample(d: np.ndarray, lo: int, hi: int, spacing: float) -> np.ndarray:
    """State indices in [lo, hi] at least ``spacing`` metres apart (first and last kept)."""
    idx = np.arange(lo, hi + 1)
    if len(idx) <= 2:
        return idx
    grid = np.arange(d[lo], d[hi], spacing)
    keep = np.unique(np.searchsorted(d[lo : hi + 1], grid) + lo)
    keep = keep[keep <= hi]
    return np.unique(np.concatenate([keep, [hi]]))


def label_session(
    graph: LaneGraph | None,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray,
    frames: np.ndarray,
    p: LabelParams,
    map_problem: str = "",
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Label the frames (state positions 0..n-1) of one session.

    Returns (frame table, voted actions, counts). The frame table has ``state`` (position), ``status``,
    ``reason``, ``action``, ``action_distance_m``, ``action_angle_deg``, ``lane_sequence_id``,
    ``match_score``, ``driven_m``, ``horizon_m``; actions have global ``position_m`` and graph lane indices.
    """
    n = len(t)
    frames = np.asarray(frames, dtype=np.int64)
    nf = len(frames)
    d = driven_distance(x, y) if n else np.zeros(0)
    status = np.full(nf, "labelled", dtype=object)
    reason = np.full(nf, "", dtype=object)
    action = np.full(nf, LANE_KEEP, dtype=object)
    dist_out = np.full(nf, np.nan)
    angle_out = np.full(nf, np.nan)
    seq_out = np.full(nf, "", dtype=object)
    score_out = np.full(nf, np.nan)
    horizon_m = np.full(nf, np.nan)
    counts = {"snapshots": 0, "unmatched_snapshots": 0}

    def fail(mask: np.ndarray, why: str) -> None:
        sel = mask & (status == "labelled")
        status[sel] = "unlabelled"
        reason[sel] = why

    def result(voted: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
        table = pd.DataFrame(
            {
                "state": frames,
                "status": status,
                "reason": reason,
                "action": action,
                "action_distance_m": dist_out,
                "action_angle_deg": angle_out,
                "lane_sequence_id": seq_out,
                "match_score": score_out,
                "driven_m": d[frames] if n else np.zeros(nf),
                "horizon_m": horizon_m,
            }
        )
        return table, voted, counts

    empty_actions = _vote([], [], p)
    if n == 0 or nf == 0:
        return result(empty_actions)
    finite = np.isfinite(x) & np.isfinite(y)
    if not finite.all():
        fail(~finite[frames], "ego position is NaN")
    duration = t[-1] - t[0]
    if duration < p.horizon_s:
        fail(np.ones(nf, bool), f"session ({duration:.1f} s) is shorter than the horizon ({p.horizon_s} s)")
    t_end = t[frames] + p.horizon_s
    fail(t_end > t[-1] + 1e-6, f"less than the horizon ({p.horizon_s} s) of future left in the session")
    horizon_m[:] = np.interp(np.minimum(t_end, t[-1]), t, d) - d[frames]
    if map_problem or graph is None or len(graph) == 0:
        fail(np.ones(nf, bool), map_problem or "map has no lanes")
        return result(empty_actions)
    xy = np.column_stack([np.nan_to_num(x[frames]), np.nan_to_num(y[frames])])
    near = graph.nearest_distance(xy)
    for k in np.nonzero((near > p.off_lane_m) & (status == "labelled"))[0]:
        status[k] = "unlabelled"
        reason[k] = f"ego off every lane (nearest centre {near[k]:.1f} m away)"

    live = status == "labelled"
    f_lo = d[frames]
    f_hi = f_lo + np.nan_to_num(horizon_m)
    if not live.any():
        return result(empty_actions)
    # snapshots: starts every spacing metres, kept where their core meets a live frame's interval
    starts = np.unique(np.searchsorted(d, np.arange(0.0, d[-1], p.snapshot_spacing_m)))
    starts = starts[starts < n - 1]
    ends = np.minimum(np.searchsorted(d, d[starts] + p.window_m, side="right") - 1, n - 1)
    core_lo = d[starts] + p.start_margin_m * (starts > 0)
    core_hi = np.where(ends >= n - 1, d[-1], d[ends] - p.end_margin_m)
    order = np.argsort(f_lo[live])
    lo_s = f_lo[live][order]
    hi_max = np.maximum.accumulate(f_hi[live][order])
    # needed: some live interval [a, b] meets [core_lo - radius, core_hi + radius] (votes near the edge)
    kk = np.searchsorted(lo_s, core_hi + p.vote_radius_m, side="right") - 1
    needed = (kk >= 0) & (hi_max[np.maximum(kk, 0)] >= core_lo - p.vote_radius_m)
    snaps: list[Snapshot] = []
    detections: list[dict] = []
    max_head = np.radians(p.max_heading_deg)
    for a, b, c0, c1 in zip(starts[needed], ends[needed], core_lo[needed], core_hi[needed], strict=True):
        si = len(snaps)
        snap = Snapshot(float(d[a]), float(d[b]), (float(c0), float(c1)))
        snaps.append(snap)
        idx = _subsample(d, int(a), int(b), p.point_spacing_m)
        idx = idx[finite[idx]]
        if len(idx) < 2 or d[idx[-1]] - d[idx[0]] < 0.5:
            snap.pieces = []  # standing still: nothing to match, no action
            continue
        ego = np.column_stack([x[idx], y[idx]])
        e = d[idx]
        h0 = float(np.arctan2(*(ego[1] - ego[0])[::-1]))
        starts_ = graph.near(ego[0], h0, p.start_radius_m, max_head)
        if not starts_:
            snap.reason = f"no lane within {p.start_radius_m} m of the ego heading its way"
            continue
        paths = dmap.enumerate_paths(
            graph, [(lane, s) for lane, s, _ in starts_], e[-1] - e[0], p.max_lane_changes, p.max_paths
        )
        best = dmap.match(graph, ego, paths, p.alpha, p.top_k)
        if best is None or best.score < p.min_score:
            snap.score = 0.0 if best is None else best.score
            snap.reason = f"no anchor path matched (best score {snap.score:.2f} < {p.min_score})"
            continue
        used = int(best.assign[-1])
        bad = [graph.ids[lane] for lane in best.path.lanes[: used + 1] if lane in graph.bad]
        if bad:
            why = "; ".join(pr["problem"] for pr in graph.problems if pr["lane_id"] == bad[0])
            snap.reason = f"lane {bad[0]} has a dangling reference ({why})"
            continue
        snap.score = best.score
        snap.sequence = _sequence_string(graph, best.path, used)
        snap.pieces = [
            (
                graph.ids[best.path.lanes[j]],
                float(e[best.assign == j].min()),
                float(e[best.assign == j].max()),
            )
            for j in range(used + 1)
            if (best.assign == j).any()
        ]
        for det in snapshot_actions(graph, ego, e, best, p):
            if snap.core[0] <= det["position_m"] <= snap.core[1]:
                detections.append({**det, "snapshot": si})
    counts["snapshots"] = len(snaps)
    counts["unmatched_snapshots"] = sum(1 for s in snaps if s.reason)
    voted = _vote(detections, snaps, p)
    for r in np.nonzero(voted["action"].isin([LEFT, RIGHT]).to_numpy())[0]:
        row = voted.iloc[r]
        voted.iat[r, voted.columns.get_loc("position_m")] = refine_lane_change(
            graph, x, y, d, float(row["position_m"]), int(row["from_lane"]), int(row["lane"]), p.window_m
        )
    voted = voted.sort_values("position_m", kind="stable").reset_index(drop=True)

    # frames: a failed snapshot covering the frame's future makes it unlabelled; else the next voted action
    s_lo = np.array([s.core[0] for s in snaps])
    s_hi = np.array([s.core[1] for s in snaps])
    a_pos = voted["position_m"].to_numpy(float)
    a_kind = voted["action"].to_numpy(object)
    a_angle = voted["angle_deg"].to_numpy(float)
    # snapshot cores are sorted by start; the cover of [lo, hi] is a contiguous run of snapshots
    first = np.searchsorted(s_hi, f_lo, side="left") if len(snaps) else np.zeros(nf, int)
    last = np.searchsorted(s_lo, f_hi, side="right") - 1 if len(snaps) else np.full(nf, -1)
    failed = np.array([bool(s.reason) for s in snaps])
    failed_cum = np.concatenate([[0], np.cumsum(failed)])
    a_next = np.searchsorted(a_pos, f_lo, side="left")
    for k in np.nonzero(status == "labelled")[0]:
        i0, i1 = int(first[k]), int(last[k])
        if i1 < i0:
            status[k], reason[k] = "unlabelled", "no snapshot covers the frame's future path"
            continue
        if failed_cum[i1 + 1] - failed_cum[i0]:
            bad_snap = snaps[i0 + int(np.argmax(failed[i0 : i1 + 1]))]
            status[k], reason[k] = "unlabelled", bad_snap.reason
            continue
        lo, hi = f_lo[k], f_hi[k]
        overlap = np.minimum(s_hi[i0 : i1 + 1], hi) - np.maximum(s_lo[i0 : i1 + 1], lo)
        snap = snaps[i0 + int(np.argmax(overlap))]
        scores = [snaps[i].score for i in range(i0, i1 + 1) if np.isfinite(snaps[i].score)]
        score_out[k] = min(scores) if scores else np.nan
        seq = [lid for lid, a, b in (snap.pieces or []) if b >= lo and a <= hi]
        seq_out[k] = _trim(snap.sequence, seq) if seq else snap.sequence
        j = int(a_next[k])
        if j < len(a_pos) and a_pos[j] <= hi:
            action[k] = a_kind[j]
            dist_out[k] = a_pos[j] - lo
            angle_out[k] = a_angle[j]
    return result(voted)


def _trim(sequence: str, lanes: list[str]) -> str:
    """The part of a snapshot's sequence string from the first to the last of ``lanes``."""
    i = sequence.find(lanes[0])
    j = sequence.rfind(lanes[-1])
    if i < 0 or j < 0:
        return sequence
    start = max(i - 1, 0) if i > 0 else 0
    return sequence[start : j + len(lanes[-1])].lstrip("/<>")
