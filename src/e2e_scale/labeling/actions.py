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

from e2e_scale.labeling.detect import SEPARATOR, Snapshot, Snapshots, dmap_snapshot, stretch_snapshots
from e2e_scale.labeling.geometry import driven_distance, lane_change_position
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import ACTIONS, LANE_KEEP, LEFT, RIGHT, TURN, UNDECIDED, LabelParams
from e2e_scale.labeling.voting import VOTE_COLUMNS, vote

__all__ = ["ACTIONS", "LANE_KEEP", "LEFT", "RIGHT", "TURN", "LabelParams", "label_session", "next_actions"]

# windows this far apart are matched as one stretch (the points between cost less than a second start) [m]
STRETCH_GAP_M = 300.0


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
    d = driven_distance(x, y) if n else np.zeros(0)
    status = np.full(nf, "labelled", dtype=object)
    reason = np.full(nf, "", dtype=object)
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
        "voted_any_fork": {},
    }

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
                "action_any_fork": action_any,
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
            found, left = stretch_snapshots(graph, x, y, d, finite, ks, a_idx[ks], b_idx[ks], snaps, p)
            detections += found
            rest.append(left)
        own = np.concatenate(rest)
    for k in own.tolist():
        snap = Snapshot()
        found = dmap_snapshot(graph, x, y, d, finite, int(a_idx[k]), int(b_idx[k]), snap, p)
        snaps.own[k], snaps.score[k], snaps.reason[k] = snap, snap.score, snap.reason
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
    voted = [r for r in with_undecided if r["action"] != UNDECIDED]
    counts["undecided_turns"] = len(with_undecided) - len(voted)
    counts["voted_any_fork"] = {
        a: sum(r["action"] == a for r in voted_any) for a in ACTIONS if a != LANE_KEEP
    }

    # frames: a failed snapshot covering the frame's future makes it unlabelled; else the next voted action
    s_lo, s_hi = snaps.core_lo, snaps.core_hi
    # snapshot cores are sorted by start; the cover of [lo, hi] is a contiguous run of snapshots
    first = np.searchsorted(s_hi, f_lo, side="left")
    last = np.searchsorted(s_lo, f_hi, side="right") - 1
    failed_cum = np.concatenate([[0], np.cumsum(failed)])
    scores = snaps.score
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
    kind, where, angle = next_actions(with_undecided, f_lo, f_hi)
    for k in np.flatnonzero((kind == UNDECIDED) & (status == "labelled")):
        row = with_undecided[int(np.searchsorted([r["position_m"] for r in with_undecided], f_lo[k]))]
        status[k] = "unlabelled"
        reason[k] = (
            f"turn or bend undecided: lane {graph.ids[row['lane']]} turns {row['angle_deg']:.0f} deg but the "
            "map crop cut the references that decide"
        )
    done = status == "labelled"
    action[done], dist_out[done], angle_out[done] = kind[done], where[done], angle[done]
    any_kind = next_actions(voted_any, f_lo, f_hi)[0]
    action_any[done] = np.where(any_kind == UNDECIDED, LANE_KEEP, any_kind)[done]
    return result(voted)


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
