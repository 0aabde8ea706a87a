"""Checks of a map's lane graph against its geometry: successors that connect, same-direction neighbours.

Real maps get both wrong (an oncoming lane given as a neighbour, a successor that starts somewhere else);
the labeler would then change lanes into oncoming traffic or follow a jump. Vectorised over every
(lane, referenced lane) pair of a map: the centre lines are concatenated once into one vertex array.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from e2e_scale.logs.checks.defects import Defect, defect

#: vertices of a neighbour searched for the one closest to its lane's middle, evenly spaced along it (a
#: few metres apart on a 100 m lane: the direction there is the direction at the closest point)
_CANDIDATES = 32


def _centres(lanes: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (N, 2), unit directions (N, 2), start offset of each lane (n + 1,)) of the centre lines.

    A vertex's direction is towards the next vertex (the last vertex: from the previous one).
    """
    pts = [np.asarray(lane.center.points, dtype=float)[:, :2] for lane in lanes]
    sizes = np.array([len(p) for p in pts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    verts = np.concatenate(pts) if pts else np.zeros((0, 2))
    step = np.zeros_like(verts)
    if len(verts) > 1:
        step[:-1] = verts[1:] - verts[:-1]
    last = offsets[1:] - 1
    multi = sizes > 1
    step[last[multi]] = verts[last[multi]] - verts[last[multi] - 1]
    norm = np.hypot(step[:, 0], step[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = step / norm[:, None]
    return verts, direction, offsets


def _pairs(lanes: Sequence[Any], index: dict[str, int], attrs: Sequence[str]) -> tuple[np.ndarray, ...]:
    """(lane position, referenced lane position, attribute index) of every reference in ``attrs``."""
    a, b, k = [], [], []
    for i, lane in enumerate(lanes):
        for j, attr in enumerate(attrs):
            for ref in sorted(getattr(lane, attr)):
                if ref in index:
                    a.append(i)
                    b.append(index[ref])
                    k.append(j)
    return np.array(a, np.int64), np.array(b, np.int64), np.array(k, np.int64)


def check_lane_geometry(
    map_id: str, lanes: Sequence[Any], file: str, max_successor_gap_m: float, max_neighbour_angle_deg: float
) -> list[Defect]:
    """Every successor starts within ``max_successor_gap_m`` of its lane's end; every left/right neighbour
    runs within ``max_neighbour_angle_deg`` of its lane's direction where the two are closest.

    ``row`` of a defect is the lane's position among the map's lanes (its element order in the file).
    Lanes without a centre line (plain reference records) are not checked.
    """
    if not lanes or not all(hasattr(lane, "center") for lane in lanes):
        return []
    verts, direction, offsets = _centres(lanes)
    index = {lane.id: i for i, lane in enumerate(lanes)}
    out: list[Defect] = []

    a, b, _k = _pairs(lanes, index, ("next_lanes",))
    if len(a):
        end, start = verts[offsets[a + 1] - 1], verts[offsets[b]]
        gap = np.hypot(*(end - start).T)
        for i in np.flatnonzero(~(gap <= max_successor_gap_m)):
            out.append(
                defect(
                    file,
                    "disconnected_successor",
                    f"lane '{lanes[a[i]].id}' ends {gap[i]:.1f} m from the start of its successor "
                    f"'{lanes[b[i]].id}' (limit {max_successor_gap_m:g} m)",
                    row=int(a[i]),
                    map_id=map_id,
                )
            )

    sides = ("adj_lanes_left", "adj_lanes_right")
    a, b, k = _pairs(lanes, index, sides)
    if len(a):
        # the lane's middle vertex, and the neighbour's vertex closest to it (segment-wise argmin over at
        # most _CANDIDATES evenly spaced vertices of the neighbour: a ring road's lane has thousands)
        mid = offsets[a] + (offsets[a + 1] - offsets[a]) // 2
        sizes = offsets[b + 1] - offsets[b]
        counts = np.minimum(sizes, _CANDIDATES)
        pair = np.repeat(np.arange(len(a)), counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        stride = np.repeat((sizes - 1) / np.maximum(counts - 1, 1), counts)
        cand = np.rint(within * stride).astype(np.int64) + np.repeat(offsets[b], counts)
        d2 = ((verts[cand] - verts[mid[pair]]) ** 2).sum(axis=1)
        best = cand[np.lexsort((d2, pair))[np.concatenate([[0], np.cumsum(counts)[:-1]])]]
        cos = (direction[mid] * direction[best]).sum(axis=1)
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        for i in np.flatnonzero(np.isfinite(angle) & (angle > max_neighbour_angle_deg)):
            out.append(
                defect(
                    file,
                    "oncoming_neighbour",
                    f"lane '{lanes[a[i]].id}' {sides[k[i]]} names '{lanes[b[i]].id}', which runs "
                    f"{angle[i]:.0f} deg against it (limit {max_neighbour_angle_deg:g} deg; neighbours must "
                    "run in the same direction)",
                    row=int(a[i]),
                    map_id=map_id,
                )
            )
    return out
