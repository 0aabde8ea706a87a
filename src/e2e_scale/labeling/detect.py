"""Detections of one session's snapshots: each snapshot's anchor path (from its stretch's lane sequence or
matched on its own) and the turns and lane changes along it, at their global positions.

A **turn** is where the sequence enters a successor that :func:`e2e_scale.labeling.topology.turn_class`
calls a turn: at a fork (a lane with several successors), where a junction lane or a lane after a turn
pocket turns by more than ``min_turn_deg``; it is placed where the ego passes the successor's start. Fork
turns are detected at any angle, so a caller can apply the threshold after the vote and report both
action mixes. Where a map crop cut the topology that decides, an ``undecided`` detection takes the turn's
place. A **lane change** is where the sequence takes a lateral edge (the map's or an imputed one), placed
where the ego crosses from the old lane into the new one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2e_scale.labeling import dmap, reasons, segments, topology
from e2e_scale.labeling.geometry import locate, subsample
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, UNDECIDED, LabelParams

SEPARATOR = {dmap.START: "", dmap.NEXT: "/", dmap.LEFT: "<", dmap.RIGHT: ">"}


@dataclass
class Snapshot:
    """What a snapshot matched on its own (its anchor paths enumerated and scored)."""

    score: float = np.nan
    margin: float = np.nan  # score less the best score of an anchor path saying something else
    reason: str = ""  # why it is unmatched: a category of e2e_scale.labeling.reasons ("" when matched)
    value: float = np.nan  # the figure behind the reason (reasons.TEXT gives its unit)
    sequence: str = ""
    pieces: list | None = None  # (lane id, global from, global to)


@dataclass
class Snapshots:
    """A session's snapshots as arrays, sorted by start, and what each one matched."""

    core_lo: np.ndarray  # where its detections count and it is counted as a voter [global m]
    core_hi: np.ndarray
    score: np.ndarray
    margin: np.ndarray
    reason: np.ndarray  # (object) why it is unmatched: a reason category ("" when matched)
    value: np.ndarray  # the figure behind the reason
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
            np.full(m, np.nan),
            np.full(m, "", dtype=object),
            np.full(m, np.nan),
            np.full(m, -1),
            np.zeros((m, 2), int),
            {},
            [],
        )


def sequence_string(graph: LaneGraph, path: dmap.AnchorPath, used: int) -> str:
    return "".join(SEPARATOR[path.kinds[j]] + graph.ids[path.lanes[j]] for j in range(used + 1))


def snapshot_actions(
    graph: LaneGraph, ego: np.ndarray, e: np.ndarray, best: dmap.Match, p: LabelParams
) -> list[dict]:
    """Actions along the best anchor path of one snapshot, at global positions ``e`` of its points."""
    path, assign = best.path, best.assign
    used = int(assign[-1])
    out = _started_in_turn(graph, path.lanes[0], ego, e, p)
    turned_at = -np.inf  # where the ego last left a turning junction lane [global m]
    for j in range(1, used + 1):
        kind, lane, prev = path.kinds[j], path.lanes[j], path.lanes[j - 1]
        if _turning(graph, prev):
            on = np.flatnonzero(assign == j - 1)
            turned_at = float(e[on[-1]]) if len(on) else float(e[np.flatnonzero(assign >= j)[0]])
        if kind in (dmap.LEFT, dmap.RIGHT):
            on_new = np.nonzero(assign >= j)[0]
            if not len(on_new) or on_new[0] == 0:
                continue
            k = int(on_new[0])
            f0 = best.dist[j - 1, k - 1] - best.dist[j, k - 1]
            f1 = best.dist[j - 1, k] - best.dist[j, k]
            t = float(np.clip(-f0 / (f1 - f0), 0.0, 1.0)) if f1 != f0 else 0.5
            pos = e[k - 1] + t * (e[k] - e[k - 1])
            if pos - turned_at <= p.turn_exit_m:
                continue  # still the turn: out of the connector into the lane beside its successor
            action = LEFT if kind == dmap.LEFT else RIGHT
            out.append(
                dict(action=action, position_m=pos, angle_deg=0.0, from_lane=prev, lane=lane, after=-1)
            )
        elif kind == dmap.NEXT:
            turn = _turn(graph, prev, lane, ego, e, p)
            if turn is not None:
                nxt = j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT
                after = _after(graph, lane, path.lanes[j + 1] if nxt else -1)
                out.append(dict(turn, from_lane=prev, lane=lane, after=after))
    return out


def _started_in_turn(graph: LaneGraph, lane: int, ego: np.ndarray, e: np.ndarray, p: LabelParams) -> list:
    """The turn into a path's first lane where the ego starts at that lane's start (within
    :data:`ENTRY_M`; a track beginning at the stop line): from the predecessor nearest the ego."""
    if not _turning(graph, lane) or not graph.predecessors[lane]:
        return []
    start = graph.centers[lane][0]
    if np.linalg.norm(ego[0] - start) > ENTRY_M:
        return []
    prev = min(
        graph.predecessors[lane],
        key=lambda q: float(np.min(np.linalg.norm(graph.centers[q] - ego[0], axis=1))),
    )
    turn = _turn(graph, prev, lane, ego, e, p)
    if turn is None:
        return []
    nxt = graph.successors[lane][0] if graph.successors[lane] else -1
    return [dict(turn, from_lane=prev, lane=lane, after=nxt)]


#: a path starting on a turning lane this close to the lane's start still shows the ego entering it [m]
ENTRY_M = 4.0


def _turning(graph: LaneGraph, lane: int) -> bool:
    """A junction lane that turns (a lateral move just after it is part of the turn)."""
    return abs(topology.turn_angle(graph, lane, 1.0)) > topology.JUNCTION_TURN_DEG


def _turn(
    graph: LaneGraph, prev: int, lane: int, ego: np.ndarray, e: np.ndarray, p: LabelParams
) -> dict | None:
    """A turn from ``prev`` into ``lane`` (a fork at any angle; a junction or pocket lane turning more than
    ``min_turn_deg``), an undecided one, or None; placed where the ego path passes the lane's start."""
    if p.min_turn_deg < 0:  # the paper's definition: every fork a turn, and only forks
        cls = topology.FORK if topology.is_fork(graph, prev) else topology.BEND
    else:
        cls = topology.turn_class(graph, prev, lane, p.min_turn_deg, p.tangent_m)
    if cls == topology.BEND:
        return None
    angle = topology.turn_angle(graph, lane, p.tangent_m)
    action = UNDECIDED if cls == topology.UNDECIDED else TURN
    return dict(action=action, position_m=locate(ego, e, graph.centers[lane][0]), angle_deg=angle)


def _after(graph: LaneGraph, lane: int, after: int) -> int:
    """The lane the ego drives after a turn lane (its first successor when the path ends there)."""
    if after < 0 and graph.successors[lane]:
        return graph.successors[lane][0]
    return after


def path_actions(
    graph: LaneGraph, path: segments.LanePath, pts: np.ndarray, e: np.ndarray, p: LabelParams
) -> list[dict]:
    """Actions along a stretch's lane sequence (ego points ``pts`` at global distances ``e``)."""
    out = _started_in_turn(graph, path.lanes[0], pts, e, p) if path.first[0] == 0 else []
    n = len(pts)
    turned_at = -np.inf  # where the ego last left a turning junction lane [global m]
    for j in range(1, len(path.lanes)):
        kind, lane, prev = path.kinds[j], path.lanes[j], path.lanes[j - 1]
        if _turning(graph, prev):
            k = (
                path.last[j - 1]
                if path.last[j - 1] >= 0
                else next((f for f in path.first[j:] if f >= 0), n - 1)
            )
            turned_at = float(e[k])
        if kind in segments.LATERAL:
            i = path.first[j]
            if i <= 0 or path.last[j - 1] != i - 1:
                continue
            if e[i] - turned_at <= p.turn_exit_m:
                continue  # still the turn: out of the connector into the lane beside its successor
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
        elif kind == dmap.NEXT:
            i = next((f for f in path.first[j:] if f >= 0), n - 1)
            lo, hi = max(i - 30, 0), min(i + 30, n - 1)
            if hi <= lo:
                continue
            turn = _turn(graph, prev, lane, pts[lo : hi + 1], e[lo : hi + 1], p)
            if turn is not None:
                nxt = j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT
                after = _after(graph, lane, path.lanes[j + 1] if nxt else -1)
                out.append(dict(turn, from_lane=prev, lane=lane, after=after))
    return out


def dmap_snapshot(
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
    """Match one snapshot on its own: enumerate its anchor paths, score them, keep the best (or a reason).

    The best path wins when it scores at least ``min_score`` and beats the best path saying something
    else (another :func:`dmap.signature`) by ``min_margin``; closer than that, the driven heading change
    decides between the two (the one whose turns agree with it by ``heading_tolerance_deg`` more), and
    where it cannot the snapshot abstains (``ambiguous``).
    """
    idx = subsample(d, a, b, p.point_spacing_m)
    idx = idx[finite[idx]]
    if len(idx) < 2 or d[idx[-1]] - d[idx[0]] < 0.5:
        snap.pieces = []  # standing still: nothing to match, no action
        return []
    ego = np.column_stack([x[idx], y[idx]])
    e = d[idx]
    corr = topology.corridor(graph, p.junction_slack_m)
    slack = corr - graph.half_width
    h0 = float(np.arctan2(*(ego[min(2, len(ego) - 1)] - ego[0])[::-1]))
    starts = graph.near(ego[0], h0, p.start_radius_m + p.junction_slack_m, np.radians(p.max_heading_deg))
    starts = [(lane, s0) for lane, s0, dist in starts if dist - slack[lane] <= p.start_radius_m]
    if not starts:
        snap.reason = reasons.NO_LANE_NEAR
        return []
    paths = dmap.enumerate_paths(graph, starts, e[-1] - e[0], p.max_lane_changes, p.max_paths)
    best = dmap.match(graph, ego, paths, p.alpha, corr)
    if best is None or best.score < p.min_score:
        snap.reason, snap.value = reasons.NO_PATH, 0.0 if best is None else best.score
        return []
    best, why, figure = decide(graph, ego, best, p)
    if best is None:
        snap.reason, snap.value = why, figure
        return []
    used = int(best.assign[-1])
    if any(lane in graph.bad for lane in best.path.lanes[: used + 1]):
        snap.reason = reasons.UNUSABLE_LANE
        return []
    snap.score, snap.margin = best.score, best.margin
    snap.sequence = sequence_string(graph, best.path, used)
    snap.pieces = [
        (graph.ids[best.path.lanes[j]], float(e[best.assign == j].min()), float(e[best.assign == j].max()))
        for j in range(used + 1)
        if (best.assign == j).any()
    ]
    return snapshot_actions(graph, ego, e, best, p)


#: a path's heading change agrees with a driven one of the same side and at least this share of it
PART_OF_TURN = 0.25


def decide(graph: LaneGraph, ego: np.ndarray, best: dmap.Match, p: LabelParams) -> tuple:
    """The anchor path the evidence picks, among those scoring at least ``min_score`` whose heading change
    over the ego's span agrees with the driven one within ``heading_tolerance_deg``: the best-scoring one
    when it beats every agreeing path that says something else (:func:`dmap.signature`) by
    ``min_margin``; else, of the paths that close, the one whose heading agrees best, when it does so by
    a third of the tolerance more than any that says otherwise. Returns (match with its margin, "", nan),
    or (None, reason category, figure) where the map cannot explain the drive."""
    driven = driven_heading_change(ego)
    agreeing, worst = [], 0.0
    for m in [best, *best.alternatives]:
        if m.score < p.min_score:
            break
        if (
            agreeing
            and m.score < agreeing[0][0].score - p.min_margin
            and any(a[2] != agreeing[0][2] for a in agreeing)
        ):
            break  # the rest can neither be close to the best agreeing path nor its first rival
        turn = dmap.heading_change(graph, m.path, m.assign, ego)
        err = abs(turn - driven)
        # a drive ending inside a junction has turned part of the way (cut corners lead the lanes there)
        partly = turn * driven > 0 and abs(driven) >= PART_OF_TURN * abs(turn)
        if err > p.heading_tolerance_deg and not partly:
            worst = max(worst, err)
            continue
        agreeing.append((m, err, dmap.signature(graph, m.path)))
    if not agreeing:
        return None, reasons.HEADING, worst
    top, _err, sig = agreeing[0]
    others = [a for a in agreeing if a[2] != sig]
    top.margin = top.score - (others[0][0].score if others else 0.0)
    if top.margin >= p.min_margin:
        return top, "", np.nan
    close = [a for a in agreeing if a[0].score >= top.score - p.min_margin]
    won = min(close, key=lambda a: a[1])
    rival = min((a[1] for a in close if a[2] != won[2]), default=np.inf)
    if rival - won[1] < p.heading_tolerance_deg / 3:
        return None, reasons.AMBIGUOUS, top.margin
    won[0].margin = won[0].score - max(a[0].score for a in close if a[2] != won[2])
    return won[0], "", np.nan


def driven_heading_change(pts: np.ndarray) -> float:
    """The ego's signed heading change along points ~1 m apart (first to last step, unwrapped) [deg]."""
    if len(pts) < 3:
        return 0.0
    step = np.diff(pts, axis=0)
    h = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    k = min(3, len(h))
    return float(np.degrees(np.mean(h[-k:]) - np.mean(h[:k])))


def stretch_snapshots(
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
    idx = subsample(d, int(a_idx[0]), int(b_idx.max()), p.point_spacing_m)
    idx = idx[finite[idx]]
    if len(idx) < 3:
        return [], ks
    pts = np.column_stack([x[idx], y[idx]])
    e = d[idx]
    corr = topology.corridor(graph, p.junction_slack_m)
    lp = segments.match_lane_path(
        graph, pts, e, p.off_lane_m, np.radians(p.max_heading_deg), p.end_margin_m, corr
    )
    n = len(e)
    w = np.gradient(e)
    inter, union = dmap.strip_terms(lp.excess)  # against the lanes' corridors, as dmap.match scores
    alt_inter, alt_union = dmap.strip_terms(lp.alt_excess)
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

    i0 = np.minimum(np.searchsorted(e, d[a_idx]), n - 1)
    i1 = np.maximum(np.searchsorted(e, d[b_idx], side="right") - 1, i0)
    # each window's sums of the per-point terms, all terms in one pass
    terms = np.vstack(
        [
            lp.broken,
            lateral,
            w,
            w * inter,
            w * union,
            w * (lp.excess <= 0),
            w * alt_inter,
            w * alt_union,
            w * (lp.alt_excess <= 0),
            bad,
        ]
    )
    c = np.concatenate([np.zeros((len(terms), 1)), np.cumsum(terms, axis=1)], axis=1)
    broken_n, lateral_n, w_n, inter_n, union_n, inside_n, alt_inter_n, alt_union_n, alt_inside_n, bad_n = (
        c[:, i1 + 1] - c[:, i0]
    )
    # the sequence's heading change over a window must agree with the driven one, or the window decides
    # between its anchor paths on its own (a wide turn nearer the straight way through, say)
    step = np.gradient(pts, axis=0)
    driven = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    lane_h = lp.heading.copy()
    gap = np.isnan(lane_h)
    lane_h[gap] = driven[gap]
    along = np.unwrap(lane_h)
    turned = np.degrees(np.abs((along[i1] - along[i0]) - (driven[i1] - driven[i0])))
    still = (i1 - i0 < 1) | (e[i1] - e[i0] < 0.5)
    clean = (
        ~still
        & (broken_n == 0)
        & (lp.delta[i0] - (corr - graph.half_width)[np.maximum(lp.lane[i0], 0)] <= p.start_radius_m)
        & (lateral_n - lateral[i0] <= p.max_lane_changes)
        & (turned <= p.heading_tolerance_deg / 3)
    )
    total = np.maximum(w_n, 1e-9)
    iou = inter_n / np.maximum(union_n, 1e-9)
    li = inside_n / total
    score = p.alpha * iou + (1 - p.alpha) * li
    # the runner-up: every point on its nearest other lane (an upper bound of any other path's score)
    alt_iou = alt_inter_n / np.maximum(alt_union_n, 1e-9)
    alt = p.alpha * alt_iou + (1 - p.alpha) * alt_inside_n / total
    has_bad = bad_n > 0
    standing = still & (d[b_idx] - d[a_idx] < 0.5)  # standing still: nothing to match, no action
    for r in np.flatnonzero(standing):
        snaps.own[int(ks[r])] = Snapshot(pieces=[])
    snaps.score[ks[clean]] = score[clean]
    snaps.margin[ks[clean]] = (score - alt)[clean]
    low = clean & (score < p.min_score)
    snaps.reason[ks[low]] = reasons.NO_PATH
    snaps.value[ks[low]] = score[low]
    snaps.reason[ks[clean & ~low & has_bad]] = reasons.UNUSABLE_LANE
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
