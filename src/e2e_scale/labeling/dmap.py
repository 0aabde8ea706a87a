"""Map-based anchor paths (DMAPs, Naumann et al. 2023) and their match against the ego's future path.

From every lane near the ego, the plausible lane sequences it could follow over the distance it really
drives next: successors and lateral moves onto same-direction neighbours. Each sequence is aligned with the
ego path (every ego point on one lane of the sequence, in order) and scored
``s = alpha * s_IoU + (1 - alpha) * s_LI`` (IoU of the two paths buffered by 1 m; share of ego points
inside the sequence's lanes). A cheap alignment cost ranks the sequences first, so only the few best get
the shapely polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from e2e_scale.labeling.graph import LaneGraph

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


def match(
    graph: LaneGraph,
    ego: np.ndarray,
    paths: list[AnchorPath],
    alpha: float,
    top_k: int,
) -> Match | None:
    """Score the anchor paths against the ego path (N, 2); the best one, or None without paths."""
    if not paths or len(ego) < 2:
        return None
    lanes = sorted({lane for p in paths for lane in p.lanes})
    pts = shapely.points(ego)
    dist = {lane: shapely.distance(graph.lines[lane], pts) for lane in lanes}
    inside = {lane: shapely.contains_xy(graph.polygons[lane], ego[:, 0], ego[:, 1]) for lane in lanes}
    ranked = []
    seen: set[AnchorPath] = set()
    for p in paths:
        d = np.stack([dist[lane] for lane in p.lanes])
        assign = _align(d, p.kinds)
        if assign is None:
            continue
        used = int(assign[-1]) + 1  # lanes after the ego's last point are not driven: drop them
        p = AnchorPath(p.lanes[:used], p.kinds[:used])
        if p in seen:
            continue
        seen.add(p)
        d = d[:used]
        cost = float(d[assign, np.arange(len(ego))].mean())
        ranked.append((cost, len(p.lanes), p, d, assign))
    ranked.sort(key=lambda r: (r[0], r[1]))
    ego_line = shapely.LineString(ego)
    ego_buf = ego_line.buffer(BUFFER_M)
    ego_area = ego_buf.area
    best: Match | None = None
    for _cost, _n, p, d, assign in ranked[:top_k]:
        proj = [shapely.line_locate_point(graph.lines[lane], pts) for lane in p.lanes]
        anchor = _pieces(graph, p, assign, proj)
        if len(anchor) >= 2:
            a_buf = shapely.LineString(anchor).buffer(BUFFER_M)
            inter = shapely.intersection(ego_buf, a_buf).area
            iou = inter / max(ego_area + a_buf.area - inter, 1e-9)
        else:
            iou = 0.0
        li = float(np.logical_or.reduce([inside[lane] for lane in p.lanes]).mean())
        score = alpha * iou + (1 - alpha) * li
        if best is None or score > best.score + 1e-9:
            best = Match(p, float(score), float(iou), li, assign, d)
    return best
