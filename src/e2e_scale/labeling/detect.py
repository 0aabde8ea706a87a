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

from e2e_scale.labeling import dmap, segments, topology
from e2e_scale.labeling.geometry import locate, subsample
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, UNDECIDED, LabelParams

SEPARATOR = {dmap.START: "", dmap.NEXT: "/", dmap.LEFT: "<", dmap.RIGHT: ">"}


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


def sequence_string(graph: LaneGraph, path: dmap.AnchorPath, used: int) -> str:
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
        elif kind == dmap.NEXT:
            turn = _turn(graph, prev, lane, ego, e, p)
            if turn is not None:
                nxt = j + 1 < len(path.lanes) and path.kinds[j + 1] == dmap.NEXT
                after = _after(graph, lane, path.lanes[j + 1] if nxt else -1)
                out.append(dict(turn, from_lane=prev, lane=lane, after=after))
    return out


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
    """Match one snapshot on its own: enumerate its anchor paths, score them, keep the best (or a reason)."""
    idx = subsample(d, a, b, p.point_spacing_m)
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
        snap.reason = _unusable(graph, bad[0])
        return []
    snap.score = best.score
    snap.sequence = sequence_string(graph, best.path, used)
    snap.pieces = [
        (graph.ids[best.path.lanes[j]], float(e[best.assign == j].min()), float(e[best.assign == j].max()))
        for j in range(used + 1)
        if (best.assign == j).any()
    ]
    return snapshot_actions(graph, ego, e, best, p)


def _unusable(graph: LaneGraph, lane_id: str) -> str:
    why = "; ".join(pr["problem"] for pr in graph.problems if pr["lane_id"] == lane_id)
    return f"lane {lane_id} is unusable ({why})"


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
        snaps.reason[ks[r]] = _unusable(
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
