"""A real-map source: Lanelet2 OSM files as trajdata VectorMaps (see docs/labeling.md).

A lanelet is a relation of a left and a right way (its bounds). Bounds are oriented so both run the same
way with the left one on the left; the centre line is the mean of the two resampled at equal arc-length
fractions. Successors share end points (the left and right end nodes of one are the start nodes of the
other); a same-direction neighbour shares a bound way with the same node order (the same way in the
opposite order is oncoming traffic, never a lane-change target). A two-way lanelet (``one_way=no``)
becomes two lanes, one per direction (the reversed one's id ends in ``-rev``). Only lanelets vehicles use
(subtypes ``road``, ``highway``, ``play_street``, ``bus_lane``, ``emergency_lane``) are kept.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.geo.frames import EARTH_RADIUS_M
from e2e_scale.labeling.graph import densify

VEHICLE_SUBTYPES = {"road", "highway", "play_street", "bus_lane", "emergency_lane"}


@dataclass
class Lanelet:
    id: str
    left_way: str
    right_way: str
    left_nodes: list[str]  # oriented in the driving direction
    right_nodes: list[str]
    left: np.ndarray  # (N, 2) map frame [m]
    right: np.ndarray
    center: np.ndarray


def _resample(points: np.ndarray, n: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])])


def parse_osm(path: Path) -> tuple[list[Lanelet], tuple[float, float], dict]:
    """The vehicle lanelets of a Lanelet2 OSM file in a local tangent plane at the nodes' mean position."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such Lanelet2 OSM file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise UserError(f"{path}: not an OSM XML file ({err})") from None
    latlon = {n.get("id"): (float(n.get("lat")), float(n.get("lon"))) for n in root.iter("node")}
    if not latlon:
        raise UserError(f"{path}: no nodes; is it a Lanelet2 OSM file?")
    lat0 = float(np.mean([v[0] for v in latlon.values()]))
    lon0 = float(np.mean([v[1] for v in latlon.values()]))
    xy = {
        k: (
            EARTH_RADIUS_M * np.radians(lon - lon0) * np.cos(np.radians(lat0)),
            EARTH_RADIUS_M * np.radians(lat - lat0),
        )
        for k, (lat, lon) in latlon.items()
    }
    ways = {w.get("id"): [nd.get("ref") for nd in w.iter("nd")] for w in root.iter("way")}
    lanelets: list[Lanelet] = []
    skipped = defaultdict(int)
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("type") != "lanelet":
            continue
        if tags.get("subtype", "road") not in VEHICLE_SUBTYPES:
            skipped[tags.get("subtype")] += 1
            continue
        members = {m.get("role"): m.get("ref") for m in rel.iter("member") if m.get("type") == "way"}
        lw, rw = members.get("left"), members.get("right")
        if lw not in ways or rw not in ways:
            skipped["missing bound"] += 1
            continue
        ln, rn = list(ways[lw]), list(ways[rw])
        if any(n not in xy for n in ln + rn) or len(ln) < 2 or len(rn) < 2:
            skipped["missing node"] += 1
            continue
        left = np.array([xy[n] for n in ln])
        right = np.array([xy[n] for n in rn])
        # both bounds the same way round
        if np.linalg.norm(left[0] - right[-1]) + np.linalg.norm(left[-1] - right[0]) < np.linalg.norm(
            left[0] - right[0]
        ) + np.linalg.norm(left[-1] - right[-1]):
            rn, right = rn[::-1], right[::-1]
        n = max(len(left), len(right), 2)
        center = 0.5 * (_resample(left, n) + _resample(right, n))
        direction = center[-1] - center[0]
        offset = left.mean(axis=0) - right.mean(axis=0)
        if direction[0] * offset[1] - direction[1] * offset[0] < 0:  # the left bound must lie on the left
            ln, rn, left, right, center = ln[::-1], rn[::-1], left[::-1], right[::-1], center[::-1]
        lanelets.append(Lanelet(rel.get("id"), lw, rw, ln, rn, left, right, center))
        if tags.get("one_way", "yes") == "no":
            lanelets.append(
                Lanelet(
                    f"{rel.get('id')}-rev", rw, lw, rn[::-1], ln[::-1], right[::-1], left[::-1], center[::-1]
                )
            )
    info = {"lanelets": len(lanelets), "skipped": dict(skipped), "origin": (lat0, lon0)}
    return lanelets, (lat0, lon0), info


def lane_records(lanelets: list[Lanelet]) -> list[dict]:
    """Plain lane records (see :func:`e2e_scale.labeling.graph.build_lane_graph`) with the topology."""
    by_start: dict[tuple[str, str], list[str]] = defaultdict(list)
    for ll in lanelets:
        by_start[(ll.left_nodes[0], ll.right_nodes[0])].append(ll.id)
    by_right_way: dict[str, list[Lanelet]] = defaultdict(list)
    by_left_way: dict[str, list[Lanelet]] = defaultdict(list)
    for ll in lanelets:
        by_right_way[ll.right_way].append(ll)
        by_left_way[ll.left_way].append(ll)
    records = []
    for ll in lanelets:
        nxt = {i for i in by_start[(ll.left_nodes[-1], ll.right_nodes[-1])] if i != ll.id}
        # same bound way, same node order: a neighbour in the same direction
        left_adj = {
            o.id for o in by_right_way[ll.left_way] if o.id != ll.id and o.right_nodes == ll.left_nodes
        }
        right_adj = {
            o.id for o in by_left_way[ll.right_way] if o.id != ll.id and o.left_nodes == ll.right_nodes
        }
        records.append(
            {
                "id": ll.id,
                "center": densify(ll.center),
                "left": densify(ll.left),
                "right": densify(ll.right),
                "next": nxt,
                "left_adj": left_adj,
                "right_adj": right_adj,
            }
        )
    prev: dict[str, set[str]] = defaultdict(set)
    for r in records:
        for j in r["next"]:
            prev[j].add(r["id"])
    for r in records:
        r["prev"] = prev[r["id"]]
    return records


def vector_map(path: Path, map_id: str = "lanelet2:mapping_example"):
    """A Lanelet2 OSM file as a trajdata VectorMap with lanes (centre lines densified to <= 1 m)."""
    from trajdata.maps.vec_map import VectorMap
    from trajdata.maps.vec_map_elements import MapElementType, Polyline, RoadLane

    lanelets, origin, _info = parse_osm(path)
    elements: dict = defaultdict(dict)
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for r in lane_records(lanelets):
        c = r["center"]
        heading = np.arctan2(*np.gradient(c, axis=0).T[::-1])
        elements[MapElementType.ROAD_LANE][r["id"]] = RoadLane(
            r["id"],
            Polyline(np.column_stack([c, np.zeros(len(c)), heading])),
            Polyline(np.column_stack([r["left"], np.zeros(len(r["left"]))])),
            Polyline(np.column_stack([r["right"], np.zeros(len(r["right"]))])),
            adj_lanes_left=r["left_adj"],
            adj_lanes_right=r["right_adj"],
            next_lanes=r["next"],
            prev_lanes=r["prev"],
        )
        lo, hi = np.minimum(lo, c.min(axis=0)), np.maximum(hi, c.max(axis=0))
    extent = np.array([lo[0] - 10, lo[1] - 10, 0.0, hi[0] + 10, hi[1] + 10, 0.0])
    return VectorMap(map_id, extent=extent, elements=elements), origin
