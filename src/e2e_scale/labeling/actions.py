"""Action labels of one session: the ego's lane sequence, actions on it, voted in the global frame.

The session's driven distance from its start is the global frame. Snapshots start every
``snapshot_spacing_m`` along it and look ``window_m`` ahead; each has a best anchor path: the lane sequence
that explains the ego's real path there (see :mod:`e2e_scale.labeling.dmap`), and reports the actions along
it at their global positions: a **turn** where the sequence enters a successor at a fork (a lane with
several successors) whose heading departs from straight by more than ``min_turn_deg``, placed where the ego
passes the successor's start; a **lane change** where it takes a lateral edge, placed where the ego crosses
from the old lane into the new one (equidistant from both centre lines). Several snapshots see each
location, so a majority vote keeps one action per location. A frame then gets the next voted action within
the distance the ego really drives over the horizon; frames with none keep the lane.

Snapshots overlap, so their anchor paths are not searched one by one: the ego's lane sequence is matched
once per stretch of the session (:mod:`e2e_scale.labeling.segments`) and every snapshot on it takes its
piece and score from there; only snapshots over a stretch the lane graph cannot chain (a gap, an
unexplained jump, the ego far from its lane at the snapshot's start) enumerate and score their own anchor
paths. ``reuse=False`` matches every snapshot on its own (the reference, and the benchmark's baseline).
"""

from __future__ import annotations

import itertools
import statistics
from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely

from e2e_scale.labeling import dmap, segments
from e2e_scale.labeling.graph import LaneGraph, wrap

LANE_KEEP, LEFT, RIGHT, TURN = "lane_keep", "lane_change_left", "lane_change_right", "turn"
ACTIONS = (LANE_KEEP, LEFT, RIGHT, TURN)
SEPARATOR = {dmap.START: "", dmap.NEXT: "/", dmap.LEFT: "<", dmap.RIGHT: ">"}
# windows this far apart are matched as one stretch (the points between cost less than a second start) [m]
STRETCH_GAP_M = 300.0
VOTE_COLUMNS = {
    "action": object,
    "position_m": float,
    "angle_deg": float,
    "votes": np.int64,
    "voters": np.int64,
    "from_lane": np.int64,
    "lane": np.int64,
    "after": np.int64,
}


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
    """What a snapshot matched on its own (its anchor paths enumerated and scored)."""

    score: float = np.nan
    reason: str = ""  # why it is unmatched ("" when matched)
    sequence: str = ""
    pieces: list | None = None  # (lane id, global from, global to)


@dataclass
class Snapshots:
    """A session's snapshots as arrays, sorted by start, and what each one matched."""

    core_lo: np.ndarray  # where its detections count and it is counted as a voter [global m]
    core_hi: np.ndarray
    score: np.ndarray
    reason: np.ndarray  # (object) why it is unmatched ("" when matched)
    stretch: np.ndarray  # the stretch whose lane sequence it takes its piece of (-1: matched on its own)
    span: np.ndarray  # (m, 2) its points in that stretch's sequence
    own: dict[int, Snapshot]
    stretches: list[tuple[segments.LanePath, np.ndarray]]  # lane sequence, its points' global distances

    @classmethod
    def empty(cls, core_lo: np.ndarray, core_hi: np.ndarray) -> Snapshots:
        m = len(core_lo)
        return cls(
            core_lo,
            core_hi,
            np.full(m, np.nan),
            np.full(m, "", dtype=object),
            np.full(m, -1),
            np.zeros((m, 2), int),
            {},
            [],
        )


def _sequence_string(graph: LaneGraph, path: dmap.AnchorPath, used: int) -> str:
    return "".join(SEPARATOR[path.kinds[j]] + graph.ids[path.lanes[j]] for j in range(used + 1))


def snapshot_actions(
    graph: LaneGraph, ego: np.ndarray, e: np.ndarray, best: dmap.Match, p: LabelParams
) -> list[dict]:
    """Actions along the best anchor path of one snapshot, at global positions ``e`` of its points."""
    path, assign = best.path, best.assign
    used = int(assign[-1])
    out = []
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
            turn = _turn(graph, lane, ego, e, p)
            if turn is not None:
                nxt = j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT
                after = _after(graph, lane, path.lanes[j + 1] if nxt else -1)
                out.append(dict(turn, from_lane=prev, lane=lane, after=after))
    return out


def _turn(graph: LaneGraph, lane: int, ego: np.ndarray, e: np.ndarray, p: LabelParams) -> dict | None:
    """A turn into ``lane`` if it turns enough: placed where the ego path ``ego`` passes the lane's start."""
    key = (lane, p.tangent_m)
    angle = graph.cache.get(key)
    if angle is None:
        angle = graph.cache[key] = local_turn_angle(graph, lane, p.tangent_m)
    if abs(angle) <= p.min_turn_deg:
        return None
    return dict(action=TURN, position_m=_locate(ego, e, graph.centers[lane][0]), angle_deg=angle)


def _locate(line: np.ndarray, e: np.ndarray, point: np.ndarray) -> float:
    """Where a polyline (N, 2), at distances ``e`` along it, passes closest to ``point`` (its distance)."""
    a, seg = line[:-1], np.diff(line, axis=0)
    n2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)
    u = np.clip(np.einsum("ij,ij->i", point - a, seg) / n2, 0.0, 1.0)
    gap = point - a - u[:, None] * seg
    k = int(np.argmin(np.einsum("ij,ij->i", gap, gap)))
    return float(e[k] + u[k] * (e[k + 1] - e[k]))


def _after(graph: LaneGraph, lane: int, after: int) -> int:
    """The lane the ego drives after a turn lane (its first successor when the path ends there)."""
    if after < 0 and graph.successors[lane]:
        return graph.successors[lane][0]
    return after


def path_actions(
    graph: LaneGraph, path: segments.LanePath, pts: np.ndarray, e: np.ndarray, p: LabelParams
) -> list[dict]:
    """Actions along a stretch's lane sequence (ego points ``pts`` at global distances ``e``)."""
    out = []
    n = len(pts)
    for j in range(1, len(path.lanes)):
        kind, lane, prev = path.kinds[j], path.lanes[j], path.lanes[j - 1]
        if kind in segments.LATERAL:
            i = path.first[j]
            if i <= 0 or path.last[j - 1] != i - 1:
                continue
            out.append(
                dict(
                    action=LEFT if kind == dmap.LEFT else RIGHT,
                    position_m=0.5 * (e[i - 1] + e[i]),  # placed on the full-rate states after the vote
                    angle_deg=0.0,
                    from_lane=prev,
                    lane=lane,
                    after=-1,
                )
            )
        elif kind == dmap.NEXT and len(graph.successors[prev]) > 1:
            i = next((f for f in path.first[j:] if f >= 0), n - 1)
            lo, hi = max(i - 30, 0), min(i + 30, n - 1)
            if hi <= lo:
                continue
            turn = _turn(graph, lane, pts[lo : hi + 1], e[lo : hi + 1], p)
            if turn is not None:
                nxt = j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT
                after = _after(graph, lane, path.lanes[j + 1] if nxt else -1)
                out.append(dict(turn, from_lane=prev, lane=lane, after=after))
    return out


def _vote(detections: list[dict], snaps: Snapshots, p: LabelParams) -> list[dict]:
    """One action per location: detections of the same action into the same lane within
    ``vote_radius_m`` of each other are one location; more than ``vote_share`` of the matched snapshots
    whose core holds it must report it (two readings of one place cannot both pass, and two turns of a
    roundabout a few metres apart stay two)."""
    if not detections:
        return []
    matched = snaps.reason == ""
    core_lo, core_hi = snaps.core_lo[matched], snaps.core_hi[matched]
    by_kind: dict[tuple, list[dict]] = {}
    for r in detections:
        by_kind.setdefault((r["action"], r["from_lane"], r["lane"]), []).append(r)
    rows = []
    for group_all in by_kind.values():
        group_all.sort(key=lambda r: r["position_m"])
        clusters, cur = [], [group_all[0]]
        for a, b in itertools.pairwise(group_all):
            if b["position_m"] - a["position_m"] > p.vote_radius_m:
                clusters.append(cur)
                cur = []
            cur.append(b)
        clusters.append(cur)
        for g in clusters:
            votes = len({r["snapshot"] for r in g})
            where = float(statistics.median([r["position_m"] for r in g]))
            voters = int(((core_lo <= where) & (core_hi >= where)).sum())
            if votes <= p.vote_share * max(voters, 1):
                continue
            first = min(g, key=lambda r: abs(r["position_m"] - where))
            rows.append(
                {
                    "action": g[0]["action"],
                    "position_m": where,
                    "angle_deg": float(statistics.median([r["angle_deg"] for r in g])),
                    "votes": votes,
                    "voters": voters,
                    "from_lane": int(first["from_lane"]),
                    "lane": int(first["lane"]),
                    "after": int(first["after"]),
                }
            )
    return rows


def lane_change_position(
    graph: LaneGraph, x: np.ndarray, y: np.ndarray, d: np.ndarray, pos: float, a: int, b: int, reach_m: float
) -> float:
    """Where the ego crosses from lane ``a`` into ``b``: equidistant from both centre lines [global m].

    On the full-rate states within ``reach_m`` of ``pos``, the crossing of ``d_a = d_b`` nearest ``pos``,
    interpolated between states (the boundary between two lanes of equal width); ``pos`` if none.
    """
    lo, hi = np.searchsorted(d, [pos - reach_m, pos + reach_m])
    lo, hi = max(int(lo) - 1, 0), min(int(hi), len(d) - 1)
    sel = np.arange(lo, hi + 1)
    sel = sel[np.isfinite(x[sel]) & np.isfinite(y[sel])]
    if len(sel) < 2:
        return pos
    pts = shapely.points(np.column_stack([x[sel], y[sel]]))
    f = shapely.distance(graph.lines[a], pts) - shapely.distance(graph.lines[b], pts)  # > 0: on b's side
    s = d[sel]
    k = np.flatnonzero((f[:-1] <= 0) & (f[1:] > 0))
    if not len(k):
        return pos
    cross = s[k] + (-f[k]) / (f[k + 1] - f[k]) * (s[k + 1] - s[k])
    return float(cross[np.argmin(np.abs(cross - pos))])


def _subsample(d: np.ndarray, lo: int, hi: int, spacing: float) -> np.ndarray:
    """State indices in [lo, hi] at least ``spacing`` metres apart (first and last kept)."""
    if hi - lo < 2:
        return np.arange(lo, hi + 1)
    keep = np.searchsorted(d[lo : hi + 1], np.arange(d[lo], d[hi], spacing)) + lo
    keep = np.concatenate([keep[keep < hi], [hi]])
    return keep[np.concatenate([[True], np.diff(keep) > 0])]


def _dmap_snapshot(
    graph: LaneGraph,
    x: np.ndarray,
    y: np.ndarray,
    d: np.ndarray,
    finite: np.ndarray,
    a: int,
    b: int,
    snap: Snapshot,
    p: LabelParams,
) -> list[dict]:
    """Match one snapshot on its own: enumerate its anchor paths, score them, keep the best (or a reason)."""
    idx = _subsample(d, a, b, p.point_spacing_m)
    idx = idx[finite[idx]]
    if len(idx) < 2 or d[idx[-1]] - d[idx[0]] < 0.5:
        snap.pieces = []  # standing still: nothing to match, no action
        return []
    ego = np.column_stack([x[idx], y[idx]])
    e = d[idx]
    h0 = float(np.arctan2(*(ego[1] - ego[0])[::-1]))
    starts = graph.near(ego[0], h0, p.start_radius_m, np.radians(p.max_heading_deg))
    if not starts:
        snap.reason = f"no lane within {p.start_radius_m} m of the ego heading its way"
        return []
    paths = dmap.enumerate_paths(
        graph, [(lane, s) for lane, s, _ in starts], e[-1] - e[0], p.max_lane_changes, p.max_paths
    )
    best = dmap.match(graph, ego, paths, p.alpha, p.top_k)
    if best is None or best.score < p.min_score:
        snap.score = 0.0 if best is None else best.score
        snap.reason = f"no anchor path matched (best score {snap.score:.2f} < {p.min_score})"
        return []
    used = int(best.assign[-1])
    bad = [graph.ids[lane] for lane in best.path.lanes[: used + 1] if lane in graph.bad]
    if bad:
        snap.reason = _dangling(graph, bad[0])
        return []
    snap.score = best.score
    snap.sequence = _sequence_string(graph, best.path, used)
    snap.pieces = [
        (graph.ids[best.path.lanes[j]], float(e[best.assign == j].min()), float(e[best.assign == j].max()))
        for j in range(used + 1)
        if (best.assign == j).any()
    ]
    return snapshot_actions(graph, ego, e, best, p)


def _dangling(graph: LaneGraph, lane_id: str) -> str:
    why = "; ".join(pr["problem"] for pr in graph.problems if pr["lane_id"] == lane_id)
    return f"lane {lane_id} has a dangling reference ({why})"


def _stretch_snapshots(
    graph: LaneGraph,
    x: np.ndarray,
    y: np.ndarray,
    d: np.ndarray,
    finite: np.ndarray,
    ks: np.ndarray,
    a_idx: np.ndarray,
    b_idx: np.ndarray,
    snaps: Snapshots,
    p: LabelParams,
) -> tuple[list[dict], np.ndarray]:
    """Snapshots ``ks`` (first states ``a_idx``, last ``b_idx``) of one stretch of nearby windows, from
    the stretch's lane sequence. Returns their detections and the snapshots that must match on their own."""
    idx = _subsample(d, int(a_idx[0]), int(b_idx.max()), p.point_spacing_m)
    idx = idx[finite[idx]]
    if len(idx) < 3:
        return [], ks
    pts = np.column_stack([x[idx], y[idx]])
    e = d[idx]
    lp = segments.match_lane_path(graph, pts, e, p.off_lane_m, np.radians(p.max_heading_deg), p.end_margin_m)
    n = len(e)
    w = np.gradient(e)
    inter, union = segments.strip_iou_terms(lp.delta)
    lateral = np.zeros(n)
    bad = np.zeros(n)
    pending_bad = False
    for j, (lane, kind, f, last) in enumerate(zip(lp.lanes, lp.kinds, lp.first, lp.last, strict=True)):
        is_bad = lane in graph.bad
        if f < 0:
            pending_bad |= is_bad
            continue
        if kind in segments.LATERAL and j:
            lateral[f] = 1
        if is_bad or pending_bad:
            bad[f : last + 1] = 1
        pending_bad = False

    def window_sum(v: np.ndarray) -> np.ndarray:
        c = np.concatenate([[0.0], np.cumsum(v)])
        return c[i1 + 1] - c[i0]

    i0 = np.minimum(np.searchsorted(e, d[a_idx]), n - 1)
    i1 = np.maximum(np.searchsorted(e, d[b_idx], side="right") - 1, i0)
    still = (i1 - i0 < 1) | (e[i1] - e[i0] < 0.5)
    clean = (
        ~still
        & (window_sum(lp.broken) == 0)
        & (lp.delta[i0] <= p.start_radius_m)
        & (window_sum(lateral) - lateral[i0] <= p.max_lane_changes)
    )
    iou = window_sum(w * inter) / np.maximum(window_sum(w * union), 1e-9)
    li = window_sum(w * lp.inside) / np.maximum(window_sum(w), 1e-9)
    score = p.alpha * iou + (1 - p.alpha) * li
    has_bad = window_sum(bad) > 0
    standing = still & (d[b_idx] - d[a_idx] < 0.5)  # standing still: nothing to match, no action
    for r in np.flatnonzero(standing):
        snaps.own[int(ks[r])] = Snapshot(pieces=[])
    snaps.score[ks[clean]] = score[clean]
    low = clean & (score < p.min_score)
    for r in np.flatnonzero(low):
        snaps.reason[ks[r]] = f"no anchor path matched (best score {score[r]:.2f} < {p.min_score})"
    for r in np.flatnonzero(clean & ~low & has_bad):
        j = int(np.flatnonzero(bad[i0[r] : i1[r] + 1])[0]) + int(i0[r])
        lanes = lp.lanes[: int(lp.entry[j]) + 1]
        snaps.reason[ks[r]] = _dangling(
            graph, next(graph.ids[la] for la in reversed(lanes) if la in graph.bad)
        )
    taken = clean & ~low & ~has_bad
    snaps.stretch[ks[taken]] = len(snaps.stretches)
    snaps.span[ks[taken]] = np.column_stack([i0, i1])[taken]
    snaps.stretches.append((lp, e))
    detections = []
    if taken.any():
        kt = ks[taken]
        c_lo, c_hi = snaps.core_lo[kt], snaps.core_hi[kt]
        for det in path_actions(graph, lp, pts, e, p):
            for k in kt[(c_lo <= det["position_m"]) & (c_hi >= det["position_m"])]:
                detections.append({**det, "snapshot": int(k)})
    return detections, ks[~clean & ~standing]


def label_session(
    graph: LaneGraph | None,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray,
    frames: np.ndarray,
    p: LabelParams,
    map_problem: str = "",
    reuse: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Label the frames (state positions 0..n-1) of one session.

    Returns (frame table, voted actions, counts). The frame table has ``state`` (position), ``status``,
    ``reason``, ``action``, ``action_distance_m``, ``action_angle_deg``, ``lane_sequence_id``,
    ``match_score``, ``driven_m``, ``horizon_m``; actions have global ``position_m`` and graph lane indices.
    ``reuse``: snapshots take their anchor path from the stretch's lane sequence (False: each is matched
    on its own, the slow reference).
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
    counts = {"snapshots": 0, "unmatched_snapshots": 0, "own_match_snapshots": 0}

    def fail(mask: np.ndarray, why: str) -> None:
        sel = mask & (status == "labelled")
        status[sel] = "unlabelled"
        reason[sel] = why

    def result(voted: list[dict]) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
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
        cols = {c: np.array([r[c] for r in voted], dtype=t) for c, t in VOTE_COLUMNS.items()}
        return table, pd.DataFrame(cols, copy=False), counts

    if n == 0 or nf == 0:
        return result([])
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
        return result([])
    xy = np.column_stack([np.nan_to_num(x[frames]), np.nan_to_num(y[frames])])
    near = graph.nearest_distance(xy)
    for k in np.nonzero((near > p.off_lane_m) & (status == "labelled"))[0]:
        status[k] = "unlabelled"
        reason[k] = f"ego off every lane (nearest centre {near[k]:.1f} m away)"

    live = status == "labelled"
    f_lo = d[frames]
    f_hi = f_lo + np.nan_to_num(horizon_m)
    if not live.any():
        return result([])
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
    a_idx, b_idx = starts[needed], ends[needed]
    snaps = Snapshots.empty(core_lo[needed], core_hi[needed])
    detections: list[dict] = []
    own = np.arange(len(a_idx))
    if reuse and len(a_idx):
        # stretches of windows no more than STRETCH_GAP_M apart: each matched once
        gap = d[a_idx[1:]] - d[b_idx[:-1]]
        cut = np.concatenate([[0], np.flatnonzero(gap > STRETCH_GAP_M) + 1, [len(a_idx)]])
        rest = []
        for c0, c1 in itertools.pairwise(cut):
            ks = np.arange(c0, c1)
            found, left = _stretch_snapshots(graph, x, y, d, finite, ks, a_idx[ks], b_idx[ks], snaps, p)
            detections += found
            rest.append(left)
        own = np.concatenate(rest)
    for k in own.tolist():
        snap = Snapshot()
        found = _dmap_snapshot(graph, x, y, d, finite, int(a_idx[k]), int(b_idx[k]), snap, p)
        snaps.own[k], snaps.score[k], snaps.reason[k] = snap, snap.score, snap.reason
        lo, hi = snaps.core_lo[k], snaps.core_hi[k]
        detections += [{**det, "snapshot": k} for det in found if lo <= det["position_m"] <= hi]
    failed = snaps.reason != ""
    counts["snapshots"] = len(a_idx)
    counts["unmatched_snapshots"] = int(failed.sum())
    counts["own_match_snapshots"] = len(own)
    voted = _vote(detections, snaps, p)
    for row in voted:
        if row["action"] in (LEFT, RIGHT):
            row["position_m"] = lane_change_position(
                graph, x, y, d, row["position_m"], row["from_lane"], row["lane"], p.vote_radius_m
            )
    voted.sort(key=lambda r: r["position_m"])

    # frames: a failed snapshot covering the frame's future makes it unlabelled; else the next voted action
    s_lo, s_hi = snaps.core_lo, snaps.core_hi
    a_pos = np.array([r["position_m"] for r in voted], float)
    a_kind = [r["action"] for r in voted]
    a_angle = [r["angle_deg"] for r in voted]
    # snapshot cores are sorted by start; the cover of [lo, hi] is a contiguous run of snapshots
    first = np.searchsorted(s_hi, f_lo, side="left")
    last = np.searchsorted(s_lo, f_hi, side="right") - 1
    failed_cum = np.concatenate([[0], np.cumsum(failed)])
    scores = snaps.score
    a_next = np.searchsorted(a_pos, f_lo, side="left")
    for k in np.nonzero(status == "labelled")[0]:
        i0, i1 = int(first[k]), int(last[k])
        if i1 < i0:
            status[k], reason[k] = "unlabelled", "no snapshot covers the frame's future path"
            continue
        if failed_cum[i1 + 1] - failed_cum[i0]:
            status[k], reason[k] = "unlabelled", snaps.reason[i0 + int(np.argmax(failed[i0 : i1 + 1]))]
            continue
        lo, hi = f_lo[k], f_hi[k]
        overlap = np.minimum(s_hi[i0 : i1 + 1], hi) - np.maximum(s_lo[i0 : i1 + 1], lo)
        cover = scores[i0 : i1 + 1]
        cover = cover[np.isfinite(cover)]
        score_out[k] = cover.min() if len(cover) else np.nan
        seq_out[k] = _frame_sequence(graph, snaps, i0 + int(np.argmax(overlap)), lo, hi)
        j = int(a_next[k])
        if j < len(a_pos) and a_pos[j] <= hi:
            action[k] = a_kind[j]
            dist_out[k] = a_pos[j] - lo
            angle_out[k] = a_angle[j]
    return result(voted)


def _frame_sequence(graph: LaneGraph, snaps: Snapshots, k: int, lo: float, hi: float) -> str:
    """Snapshot ``k``'s matched lanes over a frame's future [lo, hi] (ids with their separators)."""
    if snaps.stretch[k] < 0:
        snap = snaps.own.get(k, Snapshot())
        seq = [lid for lid, a, b in (snap.pieces or []) if b >= lo and a <= hi]
        return _trim(snap.sequence, seq) if seq else snap.sequence
    lp, e = snaps.stretches[snaps.stretch[k]]
    i0, i1 = snaps.span[k]
    j0, j1 = int(lp.entry[i0]), int(lp.entry[i1])
    held = [
        j
        for j in range(j0, j1 + 1)
        if lp.first[j] >= 0 and e[min(lp.last[j], i1)] >= lo and e[max(lp.first[j], i0)] <= hi
    ]
    if not held:
        held = [j0]
    parts = [graph.ids[lp.lanes[held[0]]]]
    parts += [SEPARATOR[lp.kinds[j]] + graph.ids[lp.lanes[j]] for j in range(held[0] + 1, held[-1] + 1)]
    return "".join(parts)


def _trim(sequence: str, lanes: list[str]) -> str:
    """The part of a snapshot's sequence string from the first to the last of ``lanes``."""
    i = sequence.find(lanes[0])
    j = sequence.rfind(lanes[-1])
    if i < 0 or j < 0:
        return sequence
    start = max(i - 1, 0) if i > 0 else 0
    return sequence[start : j + len(lanes[-1])].lstrip("/<>")
