"""The ego's lane sequence over a stretch of a session, matched once and reused by every snapshot on it.

Matching each snapshot from scratch (enumerate its anchor paths, align each with the ego path, score the
best with shapely buffers) costs milliseconds, and with sparse camera frames every frame needs its own few
snapshots. But snapshots overlap: where the ego's lanes form one connected lane sequence, every snapshot's
best anchor path is that sequence's piece under its window. So the sequence is found once per stretch:

1. each ego point's nearest lane centre among lanes heading its way (a vertex KD-tree, then the exact
   distance to the two centre-line segments at that vertex);
2. the runs of equal nearest lanes are chained through the lane graph: a successor, a lateral move, or a
   successor of a successor (a lane too short to hold a point). Where branches still overlap after a fork
   (or the ego drifts along a lane boundary) the nearest lane flickers between lanes that are not linked;
   such a detour no longer than ``overlap_m`` is folded into the lane that follows it, as the monotone
   alignment of a whole anchor path would assign it. What cannot be chained is *broken*: snapshots over it
   fall back to their own anchor-path enumeration (:mod:`e2e_scale.labeling.dmap`).

Each point is its own nearest lane's, so no anchor path of a window aligns better than the sequence's
piece: it is the window's best-aligned anchor path, and its score (the buffered IoU per metre of path, see
:func:`e2e_scale.labeling.dmap.strip_terms`, and the share of points inside its lanes) is the best.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2e_scale.labeling import topology
from e2e_scale.labeling.dmap import LEFT, NEXT, RIGHT, START
from e2e_scale.labeling.graph import LaneGraph

CANDIDATE_VERTICES = 12  # nearest centre-line vertices looked at per point (several lanes overlap at forks)


@dataclass
class LanePath:
    """The chained lane sequence of a stretch of ego points (entries in driving order)."""

    lanes: list[int]
    kinds: list[str]  # how each entry is entered: start (after a break), next, left, right
    first: list[int]  # first ego point on the entry (-1: a short lane driven between two points)
    last: list[int]
    lane: np.ndarray  # (N,) lane of each ego point (-1: none near)
    entry: np.ndarray  # (N,) entry of each ego point (-1: none)
    delta: np.ndarray  # (N,) distance of each ego point to its lane's centre line [m] (inf: none)
    excess: np.ndarray  # (N,) how far the point lies outside its lane's corridor [m] (0: inside)
    alt_delta: np.ndarray  # (N,) distance to the nearest other lane's centre line (its vertices) [m]
    alt_excess: np.ndarray  # (N,) ... outside that lane's corridor [m]
    heading: np.ndarray  # (N,) its lane's heading at the point's nearest vertex [rad] (nan: none)
    broken: np.ndarray  # (N,) the sequence cannot be chained here: snapshots over it match on their own


def candidates(
    graph: LaneGraph, pts: np.ndarray, direction: np.ndarray, radius: float, max_heading_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lane, vertex distance, vertex) of the nearest centre-line vertices heading the ego's way, (N, k).

    ``direction``: (N, 2) unit vectors of the ego's heading at the points.
    """
    k = min(CANDIDATE_VERTICES, len(graph.tree.data))
    dist, vert = graph.tree.query(pts, k=k, distance_upper_bound=radius)
    dist, vert = dist.reshape(len(pts), k), vert.reshape(len(pts), k)
    ok = np.isfinite(dist)
    vert = np.where(ok, vert, 0)
    tangent = graph.vertex_direction[vert]
    cos = tangent[..., 0] * direction[:, None, 0] + tangent[..., 1] * direction[:, None, 1]
    ok &= cos >= np.cos(max_heading_rad)
    return np.where(ok, graph.vertex_lane[vert], -1), np.where(ok, dist, np.inf), vert


def project(graph: LaneGraph, pts: np.ndarray, vert: np.ndarray) -> np.ndarray:
    """Distance from each point to its lane's centre line over the two segments at vertex ``vert`` [m]."""
    lane = graph.vertex_lane[vert]
    lo, hi = graph.vertex_offset[lane], graph.vertex_offset[lane + 1] - 1
    v = graph.tree.data
    best = np.linalg.norm(pts - v[vert], axis=1)
    for a, b in ((np.maximum(vert - 1, lo), vert), (vert, np.minimum(vert + 1, hi))):
        seg = v[b] - v[a]
        n2 = np.einsum("ij,ij->i", seg, seg)
        u = np.clip(np.einsum("ij,ij->i", pts - v[a], seg) / np.maximum(n2, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(pts - v[a] - u[:, None] * seg, axis=1))
    return best


def _link(graph: LaneGraph, a: int, b: int) -> tuple[str, int] | None:
    """How the ego gets from lane ``a`` to ``b``: (kind, lane in between or -1), None if it cannot."""
    kind = graph.edge_kind.get((a, b))
    if kind is not None:
        return kind, -1
    if (a, b) in topology.side_next(graph):  # out of a turn into the lane beside its successor
        return NEXT, -1
    for c in graph.successors[a]:
        if b in graph.successors[c]:
            return NEXT, c
    return None


def match_lane_path(
    graph: LaneGraph,
    pts: np.ndarray,
    e: np.ndarray,
    radius: float,
    max_heading_rad: float,
    overlap_m: float,
    corridor: np.ndarray | None = None,
) -> LanePath:
    """The lane sequence of ego points ``pts`` (N, 2) at global distances ``e``, chained through the graph.

    ``corridor``: (lanes,) how far from its centre a point still drives on each lane [m] (default: the
    lanes' half-widths). A lane is a candidate within ``radius`` plus its corridor's excess over its
    half-width (a junction lane's slack); the nearest lane is the one the point is least outside the
    corridor of, then the nearest centre line.
    """
    n = len(pts)
    corr = graph.half_width if corridor is None else corridor
    slack = corr - graph.half_width
    step = np.gradient(pts, axis=0) if n > 1 else np.ones((n, 2))
    direction = step / np.maximum(np.linalg.norm(step, axis=1), 1e-9)[:, None]
    c_lane, c_dist, c_vert = candidates(
        graph, pts, direction, radius + float(slack.max(initial=0.0)), max_heading_rad
    )
    lane_c = np.maximum(c_lane, 0)
    c_dist = np.where(c_dist - slack[lane_c] <= radius, c_dist, np.inf)
    key = np.maximum(c_dist - corr[lane_c], 0.0) * 10.0 + c_dist
    j = np.argmin(key, axis=1)
    rows = np.arange(n)
    near = np.where(np.isfinite(c_dist[rows, j]), c_lane[rows, j], -1)
    cut = np.concatenate([[0], np.flatnonzero(np.diff(near)) + 1, [n]])
    lanes: list[int] = []
    kinds: list[str] = []
    first: list[int] = []
    last: list[int] = []
    broken = np.zeros(n, bool)
    runs = list(zip(cut[:-1].tolist(), (cut[1:] - 1).tolist(), strict=True))
    restart = True
    ri = -1
    while ri + 1 < len(runs):
        ri += 1
        r0, r1 = runs[ri]
        lane = int(near[r0])
        if lane < 0:
            broken[r0 : r1 + 1] = True
            restart = True
            continue
        if restart:
            lanes.append(lane), kinds.append(START), first.append(r0), last.append(r1)
            restart = False
            continue
        if lane == lanes[-1]:
            last[-1] = r1
            continue
        link = _link(graph, lanes[-1], lane)
        # back to the lane before a short detour (drift along a boundary): the detour was that lane's
        if (
            len(lanes) >= 2
            and lanes[-2] == lane
            and first[-1] >= 0
            and e[last[-1]] - e[first[-1]] <= overlap_m
        ):
            _pop(lanes, kinds, first, last)
            last[-1] = r1
            continue
        if link is None and kinds[-1] == START and e[last[-1]] - e[first[-1]] <= overlap_m:
            lanes[-1], last[-1] = lane, r1  # a short, unlinkable start: overlapping lanes where it began
            continue
        if link is None:
            # a sibling of a lane just entered (overlapping branches after a fork): fold the detour in
            k, fold = len(lanes) - 2, None
            while k >= 0:
                held = [f for f in first[k + 1 :] if f >= 0]
                start = held[0] if held else r0
                if e[r0] - e[start] > overlap_m:
                    break
                if lanes[k] == lane or _link(graph, lanes[k], lane) is not None:
                    fold = start
                    break
                k -= 1
            if fold is not None:
                del lanes[k + 1 :], kinds[k + 1 :], first[k + 1 :], last[k + 1 :]
                if lanes[-1] == lane:  # back on that lane itself
                    last[-1] = r1
                    continue
                link, r0 = _link(graph, lanes[-1], lane), fold
        if link is None:
            # a branch merging into the lane ahead (overlapping before a join): the lane entered next
            # links to the current one, so the detour's points are the current lane's
            rj, fold = ri + 1, None
            while fold is None:
                if rj == len(runs):  # ... or the stretch ends within the overlap
                    fold = rj - 1 if e[-1] - e[r0] <= overlap_m else -1
                elif e[runs[rj][0]] - e[r0] > overlap_m or near[runs[rj][0]] < 0:
                    fold = -1
                elif near[runs[rj][0]] == lanes[-1] or _link(graph, lanes[-1], int(near[runs[rj][0]])):
                    fold = rj - 1
                rj += 1
            if fold >= 0:
                last[-1] = runs[fold][1]
                ri = fold
                continue
            broken[max(r0 - 1, 0) : r0 + 1] = True
            lanes.append(lane), kinds.append(START), first.append(r0), last.append(r1)
            continue
        kind, via = link
        if via >= 0:
            lanes.append(via), kinds.append(NEXT), first.append(-1), last.append(-1)
        lanes.append(lane), kinds.append(kind), first.append(r0), last.append(r1)
    entry = np.full(n, -1)
    for i, (f, la) in enumerate(zip(first, last, strict=True)):
        if f >= 0:
            entry[f : la + 1] = i
    lane_of = np.where(entry >= 0, np.asarray([*lanes, -1])[entry], -1)
    # distance to the point's own lane: the nearest of its candidate vertices on that lane, then exact
    on = (c_lane == lane_of[:, None]) & (lane_of[:, None] >= 0)
    masked = np.where(on, c_dist, np.inf)
    jj = np.argmin(masked, axis=1)
    has = np.isfinite(masked[rows, jj])
    delta = np.full(n, np.inf)
    heading = np.full(n, np.nan)
    if has.any():
        delta[has] = project(graph, pts[has], c_vert[rows, jj][has])
        heading[has] = graph.vertex_heading[c_vert[rows, jj][has]]
    broken |= (lane_of >= 0) & ~has  # folded into a lane that is not near: no honest distance
    excess = np.maximum(delta - corr[np.maximum(lane_of, 0)], 0.0)  # inf where no lane
    # the nearest other lane's excess (from its vertices): how well the runner-up explains each point
    other = np.where(c_lane != lane_of[:, None], c_dist, np.inf)
    jo = np.argmin(np.maximum(other - corr[lane_c], 0.0) * 10.0 + other, axis=1) if other.shape[1] else None
    alt = other[rows, jo] if jo is not None else np.full(n, np.inf)
    alt_excess = np.maximum(alt - corr[lane_c[rows, jo]], 0.0) if jo is not None else alt
    return LanePath(
        lanes, kinds, first, last, lane_of, entry, delta, excess, alt, alt_excess, heading, broken
    )


def _pop(lanes: list, kinds: list, first: list, last: list) -> None:
    for seq in (lanes, kinds, first, last):
        seq.pop()
    while first and first[-1] < 0:  # a point-less lane in between goes with the detour
        for seq in (lanes, kinds, first, last):
            seq.pop()


LATERAL = (LEFT, RIGHT)
