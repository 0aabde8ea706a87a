"""Action labels of one session: the ego's lane sequence, actions on it, voted in the global frame.

The session's driven distance from its start is the global frame. Snapshots start every
``snapshot_spacing_m`` along it and look ``window_m`` ahead; each has a best anchor path: the lane sequence
that explains the ego's real path there (see :mod:`e2e_scale.labeling.dmap`), and reports the actions along
it at their global positions: a **turn** where the sequence enters a successor at a fork (a lane with
several successors) whose heading departs from straight by more than ``min_turn_deg``, or a junction lane
or the lane after a turn pocket that turns that much (:mod:`e2e_scale.labeling.topology`), placed where the
ego passes the successor's start; a **lane change** where it takes a lateral edge, placed where the ego
crosses from the old lane into the new one (equidistant from both centre lines). Several snapshots see each
location, so a majority vote keeps one action per location. A frame then gets the next voted action within
the distance the ego really drives over the horizon; frames with none keep the lane, and frames whose next
action is a place the map cannot decide (a turn or a bend where a crop cut the topology) are unlabelled.

The paper calls every fork a turn ("all cases with multiple outgoing longitudinal edges"); the
``min_turn_deg`` threshold is ours. Turns are detected with no threshold and the threshold is applied to
the detections before the vote (the vote groups by action and lanes, so this is exactly the labelling a
run with the threshold gives); the frame table also carries ``action_any_fork``, the action with every fork
a turn, so the effect of the threshold on the action mix can be reported.

Snapshots overlap, so their anchor paths are not searched one by one: the ego's lane sequence is matched
once per stretch of the session (:mod:`e2e_scale.labeling.segments`) and every snapshot on it takes its
piece and score from there; only snapshots over a stretch the lane graph cannot chain (a gap, an
unexplained jump, the ego far from its lane at the snapshot's start) enumerate and score their own anchor
paths. ``reuse=False`` matches every snapshot on its own (the reference, and the benchmark's baseline).
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pyarrow as pa

from e2e_scale.labeling import reasons, topology
from e2e_scale.labeling.detect import (
    ENTRY_M,
    Snapshot,
    Snapshots,
    dmap_snapshot,
    stretch_snapshots,
)
from e2e_scale.labeling.geometry import driven_distance, lane_change_position
from e2e_scale.labeling.graph import LaneGraph, wrap
from e2e_scale.labeling.params import ACTIONS, LANE_KEEP, LEFT, RIGHT, TURN, UNDECIDED, LabelParams
from e2e_scale.labeling.sequences import frame_sequences
from e2e_scale.labeling.voting import VOTE_COLUMNS, vote

__all__ = ["ACTIONS", "LANE_KEEP", "LEFT", "RIGHT", "TURN", "LabelParams", "label_session", "next_actions"]

# windows this far apart are matched as one stretch (the points between cost less than a second start) [m]
STRETCH_GAP_M = 300.0
HEADING_CHORD_M = 4.0  # a turn's driven heading change: ego chords this long [m]
HEADING_REACH_M = 10.0  # ... this far before and after its turn lane [m]
DISAGREES = "heading_disagrees"  # a voted turn the driven heading change contradicts: never a label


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
    ``match_score``, ``driven_m``, ``horizon_m`` and ``action_any_fork`` (the action when every fork
    successor is a turn, ``min_turn_deg`` ignored); actions have global ``position_m`` and graph lane
    indices, and are those of ``min_turn_deg``; ``counts["voted_any_fork"]`` counts the voted actions
    without it.
    ``reuse``: snapshots take their anchor path from the stretch's lane sequence (False: each is matched
    on its own, the slow reference).
    """
    n = len(t)
    frames = np.asarray(frames, dtype=np.int64)
    nf = len(frames)
    d = driven_distance(x, y, t) if n else np.zeros(0)
    status = np.full(nf, "labelled", dtype=object)
    reason = np.full(nf, "", dtype=object)
    category = np.full(nf, "", dtype=object)
    value = np.full(nf, np.nan)
    margin_out = np.full(nf, np.nan)
    action = np.full(nf, LANE_KEEP, dtype=object)
    action_any = np.full(nf, LANE_KEEP, dtype=object)
    dist_out = np.full(nf, np.nan)
    angle_out = np.full(nf, np.nan)
    seq_out = np.full(nf, "", dtype=object)
    score_out = np.full(nf, np.nan)
    horizon_m = np.full(nf, np.nan)
    counts: dict = {
        "snapshots": 0,
        "unmatched_snapshots": 0,
        "own_match_snapshots": 0,
        "undecided_turns": 0,
        "heading_rejected_turns": 0,
        "voted_any_fork": {},
    }

    def fail(mask: np.ndarray, why: str, figure: np.ndarray | float = np.nan) -> None:
        sel = mask & (status == "labelled")
        status[sel] = "unlabelled"
        reason[sel] = reasons.text(why)
        category[sel] = why
        value[sel] = np.broadcast_to(figure, sel.shape)[sel]

    def result(voted: list[dict]) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
        table = text_frame(
            {
                "state": frames.copy(),  # the caller's array, maybe
                "status": status,
                "reason": reason,
                "reason_category": category,
                "reason_value": value,
                "action": action,
                "action_distance_m": dist_out,
                "action_angle_deg": angle_out,
                "lane_sequence_id": seq_out,
                "match_score": score_out,
                "match_margin": margin_out,
                "driven_m": d[frames] if n else np.zeros(nf),
                "horizon_m": horizon_m,
                "action_any_fork": action_any,
            }
        )
        cols = {c: np.array([r[c] for r in voted], dtype=t) for c, t in VOTE_COLUMNS.items()}
        return table, text_frame(cols), counts

    if n == 0 or nf == 0:
        return result([])
    finite = np.isfinite(x) & np.isfinite(y)
    if not finite.all():
        fail(~finite[frames], reasons.EGO_NAN)
    duration = t[-1] - t[0]
    if duration < p.horizon_s:
        fail(np.ones(nf, bool), reasons.SHORT_SESSION, duration)
    t_end = t[frames] + p.horizon_s
    fail(t_end > t[-1] + 1e-6, reasons.NO_FUTURE, t[-1] - t[frames])
    horizon_m[:] = np.interp(np.minimum(t_end, t[-1]), t, d) - d[frames]
    if map_problem or graph is None or len(graph) == 0:
        fail(
            np.ones(nf, bool),
            reasons.NO_MAP if map_problem == reasons.text(reasons.NO_MAP) else reasons.MAP_UNREADABLE,
        )
        reason[:] = map_problem or "map has no lanes"  # the map's own problem: one text per map
        return result([])
    xy = np.column_stack([np.nan_to_num(x[frames]), np.nan_to_num(y[frames])])
    slack = topology.corridor(graph, p.junction_slack_m) - graph.half_width
    near, vert = graph.tree.query(xy)
    outside = near - slack[graph.vertex_lane[np.minimum(vert, len(graph.vertex_lane) - 1)]]
    fail(outside > p.off_lane_m, reasons.OFF_MAP, outside - p.off_lane_m)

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
            found, left = stretch_snapshots(graph, x, y, d, finite, ks, a_idx[ks], b_idx[ks], snaps, p)
            detections += found
            rest.append(left)
        own = np.concatenate(rest)
    for k in own.tolist():
        snap = Snapshot()
        found = dmap_snapshot(graph, x, y, d, finite, int(a_idx[k]), int(b_idx[k]), snap, p)
        snaps.own[k], snaps.score[k], snaps.reason[k] = snap, snap.score, snap.reason
        snaps.margin[k], snaps.value[k] = snap.margin, snap.value
        lo, hi = snaps.core_lo[k], snaps.core_hi[k]
        detections += [{**det, "snapshot": k} for det in found if lo <= det["position_m"] <= hi]
    failed = snaps.reason != ""
    counts["snapshots"] = len(a_idx)
    counts["unmatched_snapshots"] = int(failed.sum())
    counts["own_match_snapshots"] = len(own)
    voted_any = vote(detections, snaps, p)
    for row in voted_any:
        if row["action"] in (LEFT, RIGHT):
            row["position_m"] = lane_change_position(
                graph, x, y, d, row["position_m"], row["from_lane"], row["lane"], p.vote_radius_m
            )
    voted_any.sort(key=lambda r: r["position_m"])
    # the threshold drops whole (action, lane) vote groups, so filtering the voted rows equals voting the
    # filtered detections
    # fork turns are detected at any angle: the threshold here drops whole (action, lane) vote groups, so
    # filtering the voted rows equals voting the filtered detections
    with_undecided = [r for r in voted_any if r["action"] != TURN or abs(r["angle_deg"]) > p.min_turn_deg]
    reach = p.off_lane_m + p.junction_slack_m
    for r in with_undecided:
        if r["action"] == TURN:
            r["heading_error"] = turn_heading_error(graph, x, y, d, r, reach)
            if r["heading_error"] > p.heading_tolerance_deg:
                r["action"] = DISAGREES
                counts["heading_rejected_turns"] += 1
    voted = [r for r in with_undecided if r["action"] not in (UNDECIDED, DISAGREES)]
    counts["undecided_turns"] = sum(r["action"] == UNDECIDED for r in with_undecided)
    counts["voted_any_fork"] = {
        a: sum(r["action"] == a for r in voted_any) for a in ACTIONS if a != LANE_KEEP
    }

    # frames: labelled where the cores of matched snapshots cover the frame's future path (the vote of
    # those decides); else unlabelled with a failed snapshot's reason there (or none covers it)
    s_lo, s_hi = snaps.core_lo, snaps.core_hi
    # snapshot cores are sorted by start; the cover of [lo, hi] is a contiguous run of snapshots
    first = np.searchsorted(s_hi, f_lo, side="left")
    last = np.searchsorted(s_lo, f_hi, side="right") - 1
    covered = _covered(s_lo[~failed], s_hi[~failed], f_lo, f_hi)
    scores = np.where(failed, np.nan, snaps.score)
    margins_all = np.where(failed, np.nan, snaps.margin)
    todo = np.flatnonzero(status == "labelled")
    held = covered[todo]
    gone = todo[~held]
    if len(gone):
        # an uncovered frame takes the reason of the first failed snapshot over it (none: no snapshot)
        at, spans = _spans(first[gone], last[gone], len(failed))
        bad = at[np.arange(len(gone)), np.argmax(failed[at], axis=1)] if at.size else np.zeros(0, int)
        has_bad = spans & (failed[bad] if at.size else np.zeros(len(gone), bool))
        status[gone] = "unlabelled"
        plain = gone[~has_bad]
        reason[plain], category[plain] = reasons.text(reasons.NO_SNAPSHOT), reasons.NO_SNAPSHOT
        why = gone[has_bad]
        category[why], value[why] = snaps.reason[bad[has_bad]], snaps.value[bad[has_bad]]
        reason[why] = [reasons.text(c) for c in snaps.reason[bad[has_bad]]]
    kept = todo[held]
    if len(kept):
        # the frame's lanes: those of the matched snapshot whose core overlaps its future path most
        at, _ = _spans(first[kept], last[kept], len(failed))
        lo, hi = f_lo[kept, None], f_hi[kept, None]
        overlap = np.minimum(s_hi[at], hi) - np.maximum(s_lo[at], lo)
        overlap[failed[at]] = -np.inf
        best = at[np.arange(len(kept)), np.argmax(overlap, axis=1)]
        seq_out[kept] = frame_sequences(graph, snaps, best, f_lo[kept], f_hi[kept])
    # each labelled frame's confidence: the lowest score and margin of the matched snapshots covering it
    done = status == "labelled"
    if done.any():
        i0, i1 = first[done], np.maximum(last[done], first[done])
        runs = np.arange(int((i1 - i0).max()) + 1)
        at = np.minimum(i0[:, None] + runs, i1[:, None])
        with np.errstate(all="ignore"):
            score_out[done] = np.fmin.reduce(scores[at], axis=1)
            margin_out[done] = np.fmin.reduce(margins_all[at], axis=1)
    kind, where, angle = next_actions(with_undecided, f_lo, f_hi)
    places = [r["position_m"] for r in with_undecided]
    for k in np.flatnonzero(np.isin(kind, (UNDECIDED, DISAGREES)) & (status == "labelled")):
        row = with_undecided[int(np.searchsorted(places, f_lo[k]))]
        why = reasons.UNDECIDED if row["action"] == UNDECIDED else reasons.HEADING
        status[k], category[k], reason[k] = "unlabelled", why, reasons.text(why)
        value[k] = row["angle_deg"] if why == reasons.UNDECIDED else row["heading_error"]
    done = status == "labelled"
    action[done], dist_out[done], angle_out[done] = kind[done], where[done], angle[done]
    any_kind = next_actions(voted_any, f_lo, f_hi)[0]
    any_kind = np.where(any_kind == DISAGREES, TURN, any_kind)
    action_any[done] = np.where(any_kind == UNDECIDED, LANE_KEEP, any_kind)[done]
    return result(voted)


#: the dtype pandas infers for a column of Python strings
TEXT = pd.StringDtype("pyarrow", na_value=np.nan)


def text_frame(columns: dict[str, np.ndarray]) -> pd.DataFrame:
    """``pd.DataFrame(columns)`` with its non-empty object columns (Python strings) made ``str`` arrays
    first: the same frame, without pandas' per-column inference, which cost a short session more than
    labelling it. The columns are not copied: the caller hands over arrays of its own."""
    return pd.DataFrame(
        {
            name: pd.arrays.ArrowStringArray(pa.array(v, type=pa.large_string()), dtype=TEXT)
            if v.dtype == object and len(v)
            else v
            for name, v in columns.items()
        },
        copy=False,
    )


def _covered(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether each interval [a, b] lies inside the union of the intervals [lo, hi] (sorted by lo)."""
    if not len(lo):
        return np.zeros(len(a), bool)
    reach = np.maximum.accumulate(hi)
    new = np.concatenate([[True], lo[1:] > reach[:-1]])
    group = np.cumsum(new) - 1
    m_lo = lo[new]
    m_hi = np.zeros(int(group[-1]) + 1)
    np.maximum.at(m_hi, group, hi)
    j = np.searchsorted(m_lo, a, side="right") - 1
    return (j >= 0) & (m_hi[np.maximum(j, 0)] >= b)


def turn_heading_error(
    graph: LaneGraph, x: np.ndarray, y: np.ndarray, d: np.ndarray, row: dict, radius: float
) -> float:
    """How far the ego's driven heading change across a voted turn departs from the map's [deg].

    Measured between the ego's places :data:`HEADING_REACH_M` before the turn lane and after it (as far
    as the session reaches, at least the lane's ends; a wide turn's swing is over there): the ego's chord
    headings there against the
    headings of the nearest lanes of the turn's way in (its lane before and their predecessors) and way
    out (the turn lane, the lanes after it and beside them) within ``radius``. Where the ego is not near
    the way out, nothing agrees (180)."""
    a = max(row["position_m"] - HEADING_REACH_M, d[0] + HEADING_CHORD_M)
    b = min(row["position_m"] + float(graph.lengths[row["lane"]]) + HEADING_REACH_M, d[-1] - HEADING_CHORD_M)
    if a > row["position_m"] + ENTRY_M or b < row["position_m"] + float(graph.lengths[row["lane"]]):
        return 0.0  # the session does not reach both sides of the turn lane: no evidence against it
    q = np.array([a - HEADING_CHORD_M, a, b, b + HEADING_CHORD_M])
    ok = np.isfinite(x) & np.isfinite(y)
    px, py = np.interp(q, d[ok], x[ok]), np.interp(q, d[ok], y[ok])
    before = np.arctan2(py[1] - py[0], px[1] - px[0])
    after = np.arctan2(py[3] - py[2], px[3] - px[2])
    way_in = {row["from_lane"], *graph.predecessors[row["from_lane"]]}
    way_in |= {q for w in list(way_in) for q in graph.predecessors[w]}
    way_out = {row["lane"], *graph.successors[row["lane"]]}
    way_out |= {q for w in list(way_out) for q in graph.successors[w]}
    way_out |= {nb for w in list(way_out) for nb in (graph.left[w], graph.right[w]) if nb is not None}
    h_in = _map_heading(graph, way_in | {row["lane"]}, np.array([px[1], py[1]]), before, radius)
    h_out = _map_heading(graph, way_out, np.array([px[2], py[2]]), after, radius)
    if h_in is None or h_out is None:
        return 180.0
    driven = wrap(after - before)
    return float(abs(np.degrees(wrap(driven - wrap(h_out - h_in)))))


def _map_heading(
    graph: LaneGraph, lanes: set[int], xy: np.ndarray, heading: float, radius: float
) -> float | None:
    """The heading of the nearest centre-line vertex of ``lanes`` within ``radius`` of ``xy`` that heads
    within 90 deg of ``heading`` [rad]; None where there is none."""
    hits = np.asarray(graph.tree.query_ball_point(xy, radius), dtype=int)
    if not len(hits):
        return None
    keep = np.zeros(len(graph), bool)
    keep[list(lanes)] = True
    hits = hits[keep[graph.vertex_lane[hits]]]
    hits = hits[np.cos(graph.vertex_heading[hits] - heading) > 0]
    if not len(hits):
        return None
    k = hits[int(np.argmin(np.linalg.norm(graph.tree.data[hits] - xy, axis=1)))]
    return float(graph.vertex_heading[k])


def next_actions(voted: list[dict], lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per frame with future [lo, hi] (global m): the first voted action at or after lo within hi, its
    distance from lo [m] and angle [deg] (lane keep, NaN, NaN where none). ``voted`` sorted by position."""
    pos = np.array([r["position_m"] for r in voted], float)
    kinds = np.array([r["action"] for r in voted] + [LANE_KEEP], dtype=object)
    angles = np.array([r["angle_deg"] for r in voted] + [np.nan], float)
    j = np.searchsorted(pos, lo, side="left")
    hit = j < len(pos)
    hit[hit] = pos[j[hit]] <= hi[hit]
    j = np.where(hit, j, len(pos))
    dist = np.where(hit, np.append(pos, np.nan)[j] - lo, np.nan)
    return kinds[j], dist, angles[j]


def _spans(i0: np.ndarray, i1: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Each row's snapshots i0..i1 as a (rows, widest) index matrix, the last one repeated to fill the row
    (a row's first maximum is then its first maximum over i0..i1), and whether the row has any (i1 >= i0;
    rows without hold index 0)."""
    spans = i1 >= i0
    if m == 0 or not spans.any():
        return np.zeros((len(i0), 0), int), spans
    lo, hi = np.where(spans, i0, 0), np.where(spans, i1, 0)
    return np.minimum(lo[:, None] + np.arange(int((hi - lo).max()) + 1), hi[:, None]), spans
