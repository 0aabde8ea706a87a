"""Lane graphs of any source to a trajdata VectorMap (the log format's map), built the way the Lanelet2
adapter builds its maps (labeling/lanelet2.py): centre lines densified to <= 1 m, heading from the centre
line, edges as polylines, successors, predecessors and same-direction neighbours.

What a source says is kept as it says it, with two exceptions the contract asks for: a neighbour of the
opposite direction is not a lane-change target (dropped and counted), and predecessors are completed from
successors (a lane's successor lists it as predecessor). References to lanes outside the map (map crops)
are kept and counted: the contract drops them where the map is read (log contract v2, item 4).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

#: a neighbour whose centre line runs against this one's (mean direction cosine below this) is oncoming
ONCOMING_COS = 0.0


@dataclass
class Lane:
    """One lane of a source map, in the map frame [m]."""

    id: str
    center: np.ndarray  # (N, 2)
    left: np.ndarray  # (M, 2) left edge
    right: np.ndarray  # (K, 2) right edge
    next: set[str] = field(default_factory=set)
    prev: set[str] = field(default_factory=set)
    left_adj: set[str] = field(default_factory=set)
    right_adj: set[str] = field(default_factory=set)


def _direction(points: np.ndarray) -> np.ndarray:
    d = points[-1] - points[0]
    n = float(np.hypot(*d))
    return d / n if n > 0 else d


def lane_graph_stats(lanes: list[Lane]) -> dict[str, int]:
    """Counts of what a map refers to but lacks (references to lanes outside it)."""
    ids = {lane.id for lane in lanes}
    refs = [r for lane in lanes for r in (*lane.next, *lane.prev, *lane.left_adj, *lane.right_adj)]
    return {"lane_refs_outside_map": sum(r not in ids for r in refs)}


def tidy(lanes: list[Lane]) -> dict[str, int]:
    """Drop oncoming neighbour links, complete predecessors from successors; counts of each (in place)."""
    by_id = {lane.id: lane for lane in lanes}
    dropped = 0
    for lane in lanes:
        d = _direction(lane.center)
        for side in ("left_adj", "right_adj"):
            keep = set()
            for other in getattr(lane, side):
                o = by_id.get(other)
                if o is not None and float(np.dot(d, _direction(o.center))) < ONCOMING_COS:
                    dropped += 1
                    continue
                keep.add(other)
            setattr(lane, side, keep)
    added = 0
    for lane in lanes:
        for nxt in lane.next:
            o = by_id.get(nxt)
            if o is not None and lane.id not in o.prev:
                o.prev.add(lane.id)
                added += 1
    return {"oncoming_neighbours_dropped": dropped, "predecessors_completed": added}


def vector_map(map_id: str, lanes: list[Lane]):
    """The lanes as a trajdata VectorMap with road lanes (z = 0)."""
    from trajdata.maps.vec_map import VectorMap
    from trajdata.maps.vec_map_elements import MapElementType, Polyline, RoadLane

    from e2e_scale.labeling.graph import densify_many, row_gradients

    elements: dict = defaultdict(dict)
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    # every lane's lines densified and centre-line headings taken in one pass each (the same floats as lane
    # by lane: a city's thousands of lanes paid ~15 small-array calls each)
    centers = densify_many([lane.center for lane in lanes])
    lefts, rights = densify_many([lane.left for lane in lanes]), densify_many([lane.right for lane in lanes])
    gradients = row_gradients(centers)
    for lane, c, left, right, d in zip(lanes, centers, lefts, rights, gradients, strict=True):
        heading = np.arctan2(d[:, 1], d[:, 0]) if len(c) > 1 else np.zeros(len(c))
        elements[MapElementType.ROAD_LANE][lane.id] = RoadLane(
            lane.id,
            Polyline(np.column_stack([c, np.zeros(len(c)), heading])),
            Polyline(np.column_stack([left, np.zeros(len(left))])),
            Polyline(np.column_stack([right, np.zeros(len(right))])),
            adj_lanes_left=set(lane.left_adj),
            adj_lanes_right=set(lane.right_adj),
            next_lanes=set(lane.next),
            prev_lanes=set(lane.prev),
        )
        lo, hi = np.minimum(lo, c.min(axis=0)), np.maximum(hi, c.max(axis=0))
    extent = np.array([lo[0] - 10, lo[1] - 10, 0.0, hi[0] + 10, hi[1] + 10, 0.0])
    return VectorMap(map_id, extent=extent, elements=elements)
