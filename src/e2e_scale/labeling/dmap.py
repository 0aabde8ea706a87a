"""Map-based anchor paths (DMAPs, Naumann et al. 2023) and their match against the ego's future path.

From every lane near the ego, the plausible lane sequences it could follow over the distance it really
drives next: successors and lateral moves onto same-direction neighbours. Each sequence is aligned with the
ego path (every ego point on one lane of the sequence, in order) and scored
``s = alpha * s_IoU + (1 - alpha) * s_LI`` against the lanes' *corridors*: each ego point's distance
outside its aligned lane's corridor (the lane's half-width, wider on junction lanes where drivers cut
corners or swing wide, see :func:`e2e_scale.labeling.topology.corridor`) gives the IoU of the two paths
buffered by 1 m per metre of path and whether the point is inside the sequence's lanes. Out of a junction
lane that turns, a sequence may step into the lane beside the mapped successor (a driver turning into the
adjacent lane). The best sequence's margin over the best one that says something else (another
:func:`signature`) is its confidence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from e2e_scale.labeling.angles import wrap
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.topology import JUNCTION_TURN_DEG, side_successors, turn_angle

NEXT, LEFT, RIGHT, START = "next", "left", "right", "start"
BUFFER_M = 1.0  # the paper's path buffer


@dataclass(frozen=True)
class AnchorPath:
    lanes: tuple[int, ...]
    kinds: tuple[str, ...]  # how each lane is entered: start, next, left, right


@dataclass
class Match:
    """The best anchor path for one ego path and how each ego point is aligned with it."""

    path: AnchorPath
    score: float
    iou: float
    inside: float
    assign: np.ndarray  # (N,) position in path.lanes of each ego point
    dist: np.ndarray  # (m, N) distance of each ego point to each path lane's centre line [m]
    margin: float = np.nan  # score less the best score of a path saying something else
    alternatives: list = field(default_factory=list)  # the other paths' matches, best first


def enumerate_paths(
    graph: LaneGraph,
    starts: list[tuple[int, float]],
    length: float,
    max_lane_changes: int,
    max_paths: int,
) -> list[AnchorPath]:
    """Every lane sequence from the start lanes (lane, arc) that covers ``length`` metres, or dead-ends.

    Lateral moves keep the longitudinal position (parallel lanes): the alignment later decides where.
    """
    beside = side_successors(graph)
    out: list[AnchorPath] = []
    seen: set[AnchorPath] = set()

    def emit(lanes: list[int], kinds: list[str]) -> None:
        p = AnchorPath(tuple(lanes), tuple(kinds))
        if p not in seen:
            seen.add(p)
            out.append(p)

    def walk(lane: int, s: float, covered: float, changes: int, lanes: list[int], kinds: list[str]) -> None:
        if len(out) >= max_paths:
            return
        remaining = graph.lengths[lane] - s
        if covered + remaining >= length:
            emit(lanes, kinds)
        else:
            nxt = [j for j in graph.successors[lane] if j not in lanes]
            nxt += [b for b in beside.get(lane, ()) if b not in lanes]
            if not nxt:
                emit(lanes, kinds)
            for j in nxt:
                walk(j, 0.0, covered + remaining, changes, [*lanes, j], [*kinds, NEXT])
        if changes >= max_lane_changes:
            return
        for side, nb in ((LEFT, graph.left[lane]), (RIGHT, graph.right[lane])):
            if nb is None or nb in lanes:
                continue
            frac = s / graph.lengths[lane] if graph.lengths[lane] > 0 else 0.0
            walk(nb, frac * graph.lengths[nb], covered, changes + 1, [*lanes, nb], [*kinds, side])

    for lane, s0 in starts:
        walk(lane, s0, 0.0, 0, [lane], [START])
    return out


def _align(dist: np.ndarray, kinds: tuple[str, ...]) -> np.ndarray | None:
    """Each ego point's lane in the sequence: the closest, made monotone (a path never goes back).

    None when the alignment skips a lane the path must really drive on: a lane entered or left by a
    lateral move needs ego points of its own (only a short lane between two successor steps may have none).
    """
    assign = np.maximum.accumulate(np.argmin(dist, axis=0))
    used = int(assign[-1])
    counts = np.bincount(assign, minlength=used + 1)
    for j in np.nonzero(counts[: used + 1] == 0)[0]:
        entered_next = j == 0 or kinds[j] == NEXT
        left_next = j == used or kinds[j + 1] == NEXT
        if not (entered_next and left_next):
            return None
    return assign


def _pieces(graph: LaneGraph, path: AnchorPath, assign: np.ndarray, proj: list[np.ndarray]) -> np.ndarray:
    """The anchor path's centre line over the ego's span: lane pieces from the first to the last point."""
    m = len(path.lanes)
    last = int(assign[-1])
    coords = []
    for j in range(last + 1):
        lane = path.lanes[j]
        arc, center = graph.arcs[lane], graph.centers[lane]
        pts = proj[j][assign == j]
        entered_next = j > 0 and path.kinds[j] == NEXT
        leaves_next = j < last and j + 1 < m and path.kinds[j + 1] == NEXT
        lo = 0.0 if entered_next or not len(pts) else float(pts.min())
        hi = arc[-1] if leaves_next or not len(pts) else float(pts.max())
        if not len(pts) and not (entered_next and leaves_next):
            continue
        inner = (arc > lo) & (arc < hi)
        start = [np.interp(lo, arc, center[:, 0]), np.interp(lo, arc, center[:, 1])]
        end = [np.interp(hi, arc, center[:, 0]), np.interp(hi, arc, center[:, 1])]
        coords.append(np.vstack([start, center[inner], end]))
    return np.concatenate(coords) if coords else np.zeros((0, 2))


def signature(graph: LaneGraph, path: AnchorPath) -> tuple:
    """What a path says the ego does: its lateral moves and the sides of its junction turns, in order
    (paths with one signature give the same labels; a lateral move out of a turn's successor is the turn)."""
    turning = [abs(turn_angle(graph, lane, 1.0)) > JUNCTION_TURN_DEG for lane in path.lanes]
    # a path starting on a turning lane says the ego turns there, as one entering it does
    out = [NEXT + ("+" if turn_angle(graph, path.lanes[0], 1.0) > 0 else "-")] if turning[0] else []
    for j in range(1, len(path.lanes)):
        kind, lane = path.kinds[j], path.lanes[j]
        if kind != NEXT:
            if not (turning[j - 1] or (j >= 2 and path.kinds[j - 1] == NEXT and turning[j - 2])):
                out.append(kind)
        elif turning[j]:
            out.append(NEXT + ("+" if turn_angle(graph, lane, 1.0) > 0 else "-"))
    return tuple(out)


def heading_change(graph: LaneGraph, path: AnchorPath, assign: np.ndarray, ego: np.ndarray) -> float:
    """The anchor path's signed heading change over the ego's span [deg]: each lane's from where the ego
    enters it (its start when entered by a successor step) to where it leaves (its end when left so)."""
    used = int(assign[-1])
    total = 0.0
    prev_out = None
    for j in range(used + 1):
        lane = path.lanes[j]
        c, arc = graph.centers[lane], graph.arcs[lane]
        if len(c) < 2:
            continue
        on = np.flatnonzero(assign == j)
        off = graph.vertex_offset[lane]
        h = graph.vertex_heading[off : off + len(c)]
        if not len(on) and j == 0:  # a start lane the ego has left already: only where it ends counts
            prev_out = h[-1]
            continue
        from_start = (j > 0 and path.kinds[j] == NEXT) or not len(on)
        to_end = (j < used and path.kinds[j + 1] == NEXT) or not len(on)
        if not (from_start and to_end):  # where the ego enters and leaves the lane along it, one call
            at = shapely.line_locate_point(graph.lines[lane], shapely.points(ego[[on[0], on[-1]]]))
        a_in = 0.0 if from_start else float(at[0])
        a_out = arc[-1] if to_end else float(at[1])
        h_in = h[min(int(np.searchsorted(arc, a_in)), len(c) - 1)]
        h_out = h[min(int(np.searchsorted(arc, a_out)), len(c) - 1)]
        if prev_out is not None:
            total += float(wrap(h_in - prev_out))
        total += _turned(graph, lane, a_in, a_out)
        prev_out = h_out
    return float(np.degrees(total))


def _turned(graph: LaneGraph, lane: int, a_in: float, a_out: float) -> float:
    """A lane's heading change between two arcs, summed vertex by vertex (a turn of more than 180 deg
    stays whole) [rad]; from the lane's cumulative heading, computed once per lane."""
    cum = graph.cache.get(("cum_heading", lane))
    if cum is None:
        off = graph.vertex_offset[lane]
        h = graph.vertex_heading[off : off + len(graph.centers[lane])]
        cum = graph.cache[("cum_heading", lane)] = np.concatenate([[0.0], np.cumsum(wrap(np.diff(h)))])
    arc = graph.arcs[lane]
    k0, k1 = (min(int(k), len(cum) - 1) for k in np.searchsorted(arc, [a_in, a_out]))
    return float(cum[k1] - cum[k0]) if k1 > k0 else 0.0


def match(
    graph: LaneGraph,
    ego: np.ndarray,
    paths: list[AnchorPath],
    alpha: float,
    corridor: np.ndarray | None = None,
) -> Match | None:
    """Score the anchor paths against the ego path (N, 2); the best one, or None without paths.

    Each ego point is aligned with one lane of a path (:func:`_align`); how far it lies outside that lane's
    ``corridor`` (default: the half-width) gives the buffered IoU per metre (:func:`strip_terms`; a point
    inside the corridor scores 1, so a turn metres off the centre line still matches its lane), and it
    is inside the path where that excess is 0. The others, best first, are the best
    match's ``alternatives`` (the caller decides between them).
    """
    if not paths or len(ego) < 2:
        return None
    corr = graph.half_width if corridor is None else corridor
    lanes = sorted({lane for p in paths for lane in p.lanes})
    # every lane's centre-line distance of every ego point, one (lanes, N) call
    table = shapely.distance(
        np.array([graph.lines[lane] for lane in lanes], dtype=object)[:, None], shapely.points(ego)
    )
    row = {lane: i for i, lane in enumerate(lanes)}
    seg = np.linalg.norm(np.diff(ego, axis=0), axis=1)
    w = np.concatenate([[0.0], seg]) + np.concatenate([seg, [0.0]])  # each point's share of the path
    scored = []
    seen: set[AnchorPath] = set()
    cols = np.arange(len(ego))
    total_w = max(w.sum(), 1e-9)
    for p in paths:
        d = table[[row[lane] for lane in p.lanes]]
        assign = _align(d, p.kinds)
        if assign is None:
            continue
        used = int(assign[-1]) + 1  # lanes after the ego's last point are not driven: drop them
        p = AnchorPath(p.lanes[:used], p.kinds[:used])
        if p in seen:
            continue
        seen.add(p)
        d = d[:used]
        near = d[assign, cols]  # each ego point's distance to its lane's centre line
        excess = np.maximum(near - corr[np.asarray(p.lanes)[assign]], 0.0)
        inter, union = strip_terms(excess)  # the ego's 1 m buffer against the lane's corridor
        iou = float((w * inter).sum() / max((w * union).sum(), 1e-9))
        li = float((w * (excess <= 0)).sum() / total_w)
        score = alpha * iou + (1 - alpha) * li
        cost = float(near.mean())
        scored.append((-score, len(p.lanes), cost, p, d, assign, iou, li))
    if not scored:
        return None
    scored.sort(key=lambda r: (r[0], r[1], r[2]))
    ranked = [Match(r[3], -r[0], r[6], r[7], r[5], r[4]) for r in scored]
    best = ranked[0]
    best.alternatives = ranked[1:]
    return best


def strip_terms(excess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per metre of path, the intersection and union widths of the ego and anchor paths buffered by 1 m,
    ``excess`` apart (the ego's distance outside the anchor lane's corridor).

    Two parallel lines ``excess`` apart, each buffered by r, overlap over ``2r - excess`` and cover
    ``2r + excess`` (from ``excess`` = 2r on they are disjoint): summed along the path, the buffered IoU
    without the round end caps.
    """
    r2 = 2.0 * BUFFER_M
    d = np.minimum(np.abs(excess), r2)
    return r2 - d, r2 + d
