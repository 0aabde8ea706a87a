"""Road topology real maps leave out or leave implicit: imputed lateral links, junction lanes, turn pockets.

Real maps often lack lateral connectivity between same-direction lanes (the paper's pipeline *imputes
missing road topology such as lateral lane connectivity*, §3.3): without it a lane change between them
cannot be labelled. And a turn is not always at a fork: a left-turn-only pocket reached by a lane change
has a single successor, the junction lane that turns. This module holds both rules as pure functions on
plain arrays and a :class:`~e2e_scale.labeling.graph.LaneGraph`.

**Imputed lateral links**: lane ``j`` becomes lane ``i``'s left (right) neighbour when, over at least half
of the shorter lane, ``j``'s centre line runs about a lane width to ``i``'s left (right) with the same
heading, their facing boundaries touch (when both have edges), and the two are not linked longitudinally.

**Turn classes** of a step from lane ``prev`` into a successor ``lane`` that turns more than the threshold:
``fork`` (``prev`` has several successors, dropped references included), ``junction`` (``lane`` crosses a
lane it is not linked to, or merges with other lanes into its successor), ``pocket`` (a lane upstream of it
on its single-successor chain had a way not turning like it: a lateral neighbour or a fork sibling), else
``bend`` (a curve of the road, lane keeping) or, where a map crop cut the references the rule needs,
``undecided``: the labeler leaves such places unlabelled rather than guess.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import shapely
from scipy.spatial import cKDTree

from e2e_scale.labeling.geometry import local_turn_angle

if TYPE_CHECKING:
    from e2e_scale.labeling.graph import LaneGraph

SAMPLE_M = 2.0  # spacing of the probe points along a lane [m]
WIDTH_TOLERANCE = 0.35  # centre lines within this share of a lane width of one lane width apart
MAX_HEADING_DEG = 15.0  # headings of side-by-side lanes agree within this [deg]
TOUCH_M = 0.6  # facing boundaries of side-by-side lanes at most this far apart [m]
MIN_OVERLAP_M = 5.0  # side by side over at least this, and half the shorter lane [m]
POCKET_M = 150.0  # a turn pocket: the way not turning is this far upstream at most [m]
EXIT_DEPTH = 4  # lanes followed from an alternative to see where it leaves the junction
JUNCTION_M = 20.0  # an alternative's way on starting this close to the turn's start is at its junction [m]
FORK, JUNCTION, POCKET, BEND, UNDECIDED = "fork", "junction", "pocket", "bend", "undecided"
TURN_CLASSES = (FORK, JUNCTION, POCKET)


def _tangents(c: np.ndarray) -> np.ndarray:
    d = np.gradient(c, axis=0)
    return d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]


def _width(center: np.ndarray, left: np.ndarray | None, right: np.ndarray | None, default: float) -> float:
    """A lane's width from its edges (median over the centre line), ``default`` without edges."""
    if left is None or right is None or len(left) < 2 or len(right) < 2:
        return default
    dl = cKDTree(left[:, :2]).query(center)[0]
    dr = cKDTree(right[:, :2]).query(center)[0]
    return float(np.median(dl + dr))


def impute_lateral(
    centers: list[np.ndarray],
    lefts: list[np.ndarray | None],
    rights: list[np.ndarray | None],
    linked: list[set[int]],
    left: list[int | None],
    right: list[int | None],
    default_width_m: float,
) -> list[tuple[int, int, str]]:
    """Lateral links the map lacks: (lane, neighbour, side) for every lane side without one.

    ``linked``: the lanes each lane is linked to longitudinally (successors and predecessors), never made
    its neighbours. ``left``/``right`` are the map's own links, left as they are. A pair found from one side
    is linked both ways where the other side has no link of its own.
    """
    n = len(centers)
    usable = [i for i in range(n) if len(centers[i]) >= 2]
    if len(usable) < 2:
        return []
    verts = np.concatenate([centers[i] for i in usable])
    owner = np.concatenate([np.full(len(centers[i]), i) for i in usable])
    vdir = np.concatenate([_tangents(centers[i]) for i in usable])
    tree = cKDTree(verts)
    cos_max = np.cos(np.radians(MAX_HEADING_DEG))
    lengths = np.array(
        [np.linalg.norm(np.diff(c, axis=0), axis=1).sum() if len(c) > 1 else 0.0 for c in centers]
    )
    widths = [_width(centers[i], lefts[i], rights[i], default_width_m) for i in range(n)]
    out: list[tuple[int, int, str]] = []
    new_left, new_right = list(left), list(right)
    for i in usable:
        c = centers[i]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        probe = np.searchsorted(arc, np.arange(0.0, arc[-1] + 1e-9, SAMPLE_M)).clip(0, len(c) - 1)
        pts, tan = c[probe], _tangents(c)[probe]
        normal = np.column_stack([-tan[:, 1], tan[:, 0]])  # to the lane's left
        for side, sign, have in (("left", 1.0, new_left), ("right", -1.0, new_right)):
            if have[i] is not None:
                continue
            w = widths[i]
            target = pts + sign * w * normal
            hits = tree.query_ball_point(target, WIDTH_TOLERANCE * w)
            count: dict[int, set[int]] = {}
            for k, hs in enumerate(hits):
                for v in hs:
                    j = int(owner[v])
                    if j == i or j in linked[i] or float(vdir[v] @ tan[k]) < cos_max:
                        continue
                    count.setdefault(j, set()).add(k)
            best, best_len = None, 0.0
            for j, ks in count.items():
                overlap = len(ks) * SAMPLE_M
                if overlap < max(MIN_OVERLAP_M, 0.5 * min(lengths[i], lengths[j])) or overlap <= best_len:
                    continue
                if not _touching(pts[sorted(ks)], side, i, j, lefts, rights):
                    continue
                best, best_len = j, overlap
            if best is None:
                continue
            have[i] = best
            out.append((i, best, side))
            other = new_right if side == "left" else new_left
            if other[best] is None:
                other[best] = i
                out.append((best, i, "right" if side == "left" else "left"))
    return out


def _touching(
    pts: np.ndarray,
    side: str,
    i: int,
    j: int,
    lefts: list[np.ndarray | None],
    rights: list[np.ndarray | None],
) -> bool:
    """Whether lane ``i``'s boundary on ``side`` touches ``j``'s facing one near ``pts`` (True: no edges)."""
    mine = lefts[i] if side == "left" else rights[i]
    theirs = rights[j] if side == "left" else lefts[j]
    if mine is None or theirs is None or len(mine) < 2 or len(theirs) < 2:
        return True
    a = cKDTree(mine[:, :2]).query(pts)[1]
    gap = cKDTree(theirs[:, :2]).query(mine[a, :2])[0]
    return bool(np.median(gap) <= TOUCH_M)


def crossing_lanes(graph: LaneGraph) -> set[int]:
    """Lanes whose centre line crosses that of a lane they share no end with: the lanes of a junction."""
    lines = np.array(graph.lines, dtype=object)
    if not len(lines):
        return set()
    tree = shapely.STRtree(lines)
    a, b = tree.query(lines, predicate="crosses")
    out: set[int] = set()
    for i, j in zip(a.tolist(), b.tolist(), strict=True):
        if i == j or _share_an_end(graph, i, j):
            continue
        out.update((i, j))
    return out


def _share_an_end(graph: LaneGraph, i: int, j: int) -> bool:
    """Linked lanes, or lanes starting or ending together (fork siblings, lanes merging): no crossing."""
    if j in graph.successors[i] or i in graph.successors[j]:
        return True
    if set(graph.predecessors[i]) & set(graph.predecessors[j]) or set(graph.successors[i]) & set(
        graph.successors[j]
    ):
        return True
    ci, cj = graph.centers[i], graph.centers[j]
    ends = [(ci[0], cj[0]), (ci[-1], cj[-1]), (ci[0], cj[-1]), (ci[-1], cj[0])]
    return any(np.linalg.norm(p - q) < 1.0 for p, q in ends)


def turn_angle(graph: LaneGraph, lane: int, tangent_m: float) -> float:
    """The lane's signed heading change between its end tangents [deg], computed once per lane."""
    key = (lane, tangent_m)
    angle = graph.cache.get(key)
    if angle is None:
        angle = graph.cache[key] = local_turn_angle(graph, lane, tangent_m)
    return angle


def is_fork(graph: LaneGraph, lane: int) -> bool:
    """Several ways on out of ``lane`` (successors the map crop dropped included)."""
    return len(graph.successors[lane]) + graph.cut_next.get(lane, 0) > 1


def turn_class(graph: LaneGraph, prev: int, lane: int, min_turn_deg: float, tangent_m: float) -> str:
    """How the step ``prev`` -> ``lane`` turns (see the module docstring); ``lane`` turning by at most
    ``min_turn_deg`` is a ``bend`` unless ``prev`` forks (the fork rule decides on the angle later)."""
    key = ("class", prev, lane, min_turn_deg, tangent_m)
    hit = graph.cache.get(key)
    if hit is not None:
        return hit
    graph.cache[key] = out = _turn_class(graph, prev, lane, min_turn_deg, tangent_m)
    return out


def _turn_class(graph: LaneGraph, prev: int, lane: int, min_turn_deg: float, tangent_m: float) -> str:
    if is_fork(graph, prev):
        return FORK
    angle = turn_angle(graph, lane, tangent_m)
    if abs(angle) <= min_turn_deg:
        return BEND
    if "crossing" not in graph.cache:
        graph.cache["crossing"] = crossing_lanes(graph)
    crossing = graph.cache["crossing"]
    if lane in crossing or any(len(graph.predecessors[s]) > 1 for s in graph.successors[lane]):
        return JUNCTION
    # the approach: lanes upstream of the turn, up to a lane split, never back into the junction before
    chain, walked, c = [prev], 0.0, prev
    while (
        walked < POCKET_M
        and len(graph.predecessors[c]) == 1
        and not _in_junction(graph, c, crossing, min_turn_deg, tangent_m)
    ):
        c = graph.predecessors[c][0]
        if c in chain or any(
            abs(turn_angle(graph, s, tangent_m)) > min_turn_deg for s in graph.successors[c]
        ):
            break  # a loop, or a fork with a turn: a junction upstream, not the split of a pocket
        chain.append(c)
        if len(graph.successors[c]) != 1:
            break  # the split upstream: its other successors are alternatives
        walked += graph.lengths[c]
    for k, c in enumerate(chain):
        step = chain[k - 1] if k else lane  # the lane the chain takes out of c
        others = [graph.left[c], graph.right[c], *(s for s in graph.successors[c] if s != step)]
        for alt in others:
            if (
                alt is not None
                and alt not in chain
                and _turns_differently(graph, alt, lane, angle, min_turn_deg, tangent_m)
            ):
                return POCKET
    near = {prev, lane, *graph.successors[lane], *chain}
    if near & graph.cut:
        return UNDECIDED
    return BEND


def _in_junction(graph: LaneGraph, c: int, crossing: set[int], min_turn_deg: float, tangent_m: float) -> bool:
    """Whether lane ``c`` lies in a junction: it crosses a lane, turns, or a fork sibling of it turns."""
    if c in crossing or abs(turn_angle(graph, c, tangent_m)) > min_turn_deg:
        return True
    siblings = (s for p in graph.predecessors[c] for s in graph.successors[p] if s != c)
    return any(abs(turn_angle(graph, s, tangent_m)) > min_turn_deg for s in siblings)


def _turns_differently(
    graph: LaneGraph, alt: int, lane: int, angle: float, min_turn_deg: float, tangent_m: float
) -> bool:
    """Whether a way on from ``alt`` (within ``EXIT_DEPTH`` lanes) leaves the junction ``lane`` turns in
    otherwise: a lane starting within ``JUNCTION_M`` of ``lane``'s start whose heading change differs from
    ``angle`` by more than the threshold (the straight way on beside a turn pocket, or the other turn)."""
    start = graph.centers[lane][0]
    frontier = [(alt, 0)]
    seen = {alt, lane}
    while frontier:
        c, depth = frontier.pop()
        a = turn_angle(graph, c, tangent_m)
        here = len(graph.centers[c]) and np.linalg.norm(graph.centers[c][0] - start) <= JUNCTION_M
        if here and abs(a - angle) > min_turn_deg:
            return True
        if abs(a) > min_turn_deg or depth + 1 >= EXIT_DEPTH:
            continue  # the branch's own turn, or as far as it is followed
        for s in graph.successors[c]:
            if s not in seen:
                seen.add(s)
                frontier.append((s, depth + 1))
    return False


#: a lane turning more than this is a junction lane: its corridor is wider and a driver may leave it into
#: its successor's same-direction neighbour [deg]
JUNCTION_TURN_DEG = 30.0


def junction_lanes(graph: LaneGraph) -> np.ndarray:
    """(lanes,) whether each lane lies in a junction: it crosses an unlinked lane, turns by more than
    :data:`JUNCTION_TURN_DEG`, leaves a fork or runs into a merge. Computed once per graph."""
    hit = graph.cache.get("junction")
    if hit is not None:
        return hit
    if "crossing" not in graph.cache:
        graph.cache["crossing"] = crossing_lanes(graph)
    out = np.zeros(len(graph), bool)
    out[list(graph.cache["crossing"])] = True
    for i in range(len(graph)):
        if abs(turn_angle(graph, i, 1.0)) > JUNCTION_TURN_DEG:
            out[i] = True
        if len(graph.successors[i]) > 1:
            out[graph.successors[i]] = True
        if any(len(graph.predecessors[s]) > 1 for s in graph.successors[i]):
            out[i] = True
    graph.cache["junction"] = out
    return out


def corridor(graph: LaneGraph, junction_slack_m: float) -> np.ndarray:
    """(lanes,) how far from its centre line a driver still drives on each lane [m]: its half-width, plus
    ``junction_slack_m`` on junction lanes (drivers cut corners and swing wide there)."""
    key = ("corridor", junction_slack_m)
    hit = graph.cache.get(key)
    if hit is None:
        hit = graph.cache[key] = graph.half_width + junction_slack_m * junction_lanes(graph)
    return hit


def side_next(graph: LaneGraph) -> dict[tuple[int, int], int]:
    """(turning lane, lane) -> the successor beside it: a driver leaving a junction lane that turns by
    more than :data:`JUNCTION_TURN_DEG` may end in its successor's same-direction neighbour (turning
    into the lane beside the mapped one): one step, the turn, no lane change. Computed once per graph."""
    hit = graph.cache.get("side_next")
    if hit is not None:
        return hit
    out: dict[tuple[int, int], int] = {}
    for i in range(len(graph)):
        if abs(turn_angle(graph, i, 1.0)) <= JUNCTION_TURN_DEG:
            continue
        for s in graph.successors[i]:
            for nb in (graph.left[s], graph.right[s]):
                if nb is not None and nb not in graph.successors[i] and (i, nb) not in graph.edge_kind:
                    out[(i, nb)] = s
    graph.cache["side_next"] = out
    return out


def side_successors(graph: LaneGraph) -> dict[int, list[int]]:
    """:func:`side_next` by turning lane: the lanes beside its successors."""
    hit = graph.cache.get("side_successors")
    if hit is None:
        hit = {}
        for a, b in side_next(graph):
            hit.setdefault(a, []).append(b)
        graph.cache["side_successors"] = hit
    return hit
