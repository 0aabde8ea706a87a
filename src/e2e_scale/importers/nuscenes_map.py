"""nuScenes' map expansion for ``format=nuscenes``: a location's lanes and lane connectors (the devkit's
``NuScenesMap``), cropped to a scene, with connectivity and divider-derived neighbours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.importers.base import Converted
from e2e_scale.importers.maps import Lane

#: a lane polygon's width (area / centre length) outside this range is not trusted [m]; the default then
LANE_WIDTH_M = (2.0, 6.0, 3.5)


class LocationMap:
    """A location's map expansion, loaded once per process: the devkit's ``NuScenesMap``, each lane's and
    connector's bounding box (from its polygon) for cropping, and discretised centre lines as needed."""

    def __init__(self, source: Path, location: str) -> None:
        from nuscenes.map_expansion.map_api import NuScenesMap

        path = source / "maps" / "expansion" / f"{location}.json"
        try:
            self.nmap = NuScenesMap(dataroot=str(source), map_name=location)
        except Exception as err:  # the devkit asserts, raises KeyError or a bare Exception (old version)
            raise UserError(f"import format=nuscenes: {path}: the devkit cannot read it ({err!r})") from None
        m = self.nmap
        nodes = {n["token"]: (n["x"], n["y"]) for n in m.node}
        self.records = [(r, "lane") for r in m.lane] + [(r, "lane_connector") for r in m.lane_connector]
        boxes, self.polygons = [], []
        for rec, _ in self.records:
            pts = np.array([nodes[t] for t in m.get("polygon", rec["polygon_token"])["exterior_node_tokens"]])
            self.polygons.append(pts)
            boxes.append([*pts.min(axis=0), *pts.max(axis=0)])
        self.boxes = np.array(boxes, dtype=float).reshape(-1, 4)
        self._geometry: dict[tuple[int, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # lane-divider nodes -> (lane, side) that reference them: lanes sharing a divider are neighbours
        self.divider: dict[str, list[tuple[str, str]]] = {}
        for rec in m.lane:
            for side in ("left", "right"):
                for seg in rec.get(f"{side}_lane_divider_segments") or []:
                    self.divider.setdefault(seg["node_token"], []).append((rec["token"], side))

    def geometry(self, i: int, resolution_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre line, left and right edge [m] of record ``i`` (a lane or connector), from its arcline
        paths, computed once per process: neighbouring scenes crop the same lanes."""
        key = (i, resolution_m)
        if key not in self._geometry:
            from nuscenes.map_expansion.arcline_path_utils import discretize_lane

            token = self.records[i][0]["token"]
            poses = discretize_lane(self.nmap.arcline_path_3.get(token, []), resolution_meters=resolution_m)
            pts = np.array(poses, dtype=float).reshape(-1, 3)[:, :2]
            if len(pts) > 1:
                pts = pts[np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-6])]
            if len(pts) < 2:
                self._geometry[key] = (pts, pts, pts)
            else:
                self._geometry[key] = (pts, *offset_edges(pts, lane_width(self.polygons[i], pts)))
        return self._geometry[key]


def location_map(source: Path, location: str) -> LocationMap:
    """The location's map, loaded once per process."""
    key = (str(source), location)
    if key not in _MAPS:
        _MAPS[key] = LocationMap(source, location)
    return _MAPS[key]


def offset_edges(center: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edges at half ``width`` either side of a centre line (the expansion's lane polygons
    have no left/right split, its connectors only a rough outline)."""
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return center + width / 2 * normal, center - width / 2 * normal


def lane_width(polygon: np.ndarray, center: np.ndarray) -> float:
    """A lane's mean width: its polygon's area over its centre line's length (the default where odd)."""
    x, y = polygon[:, 0], polygon[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    length = float(np.hypot(*np.diff(center, axis=0).T).sum())
    lo, hi, default = LANE_WIDTH_M
    w = area / length if length > 0 else default
    return w if lo <= w <= hi else default


def scene_lanes(lm: LocationMap, track, margin_m: float, conv: Converted, resolution_m: float = 1.0):
    """The car lanes and lane connectors whose polygons come within ``margin_m`` of the scene's poses,
    with the connectivity layer's links (to lanes outside the crop too) and divider-derived neighbours."""
    m = lm.nmap
    box = np.array([track.x.min() - margin_m, track.y.min() - margin_m, track.x.max(), track.y.max()])
    box[2:] += margin_m
    b = lm.boxes
    inside = (b[:, 0] <= box[2]) & (b[:, 2] >= box[0]) & (b[:, 1] <= box[3]) & (b[:, 3] >= box[1])
    lanes, bikes = [], set()
    for i in np.flatnonzero(inside):
        rec, layer = lm.records[i]
        token = rec["token"]
        if layer == "lane" and rec.get("lane_type", "CAR") != "CAR":
            bikes.add(token)
            conv.count("lanes_not_for_cars")
            continue
        center, left, right = lm.geometry(int(i), resolution_m)
        if len(center) < 2:
            conv.count("lanes_without_arcline_path")
            continue
        links = m.connectivity.get(token, {})
        lane = Lane(
            token,
            center,
            left,
            right,
            next=set(links.get("outgoing", [])),
            prev=set(links.get("incoming", [])),
        )
        if layer == "lane":
            lane.left_adj, lane.right_adj = neighbours(lm, rec)
        lanes.append(lane)
    for lane in lanes:  # bike lanes left out take their links with them
        for attr in ("next", "prev", "left_adj", "right_adj"):
            setattr(lane, attr, getattr(lane, attr) - bikes)
    return lanes


def neighbours(lm: LocationMap, rec: dict) -> tuple[set[str], set[str]]:
    """Left and right neighbours of a lane: the lanes referencing two or more of the nodes of its left or
    right lane divider (whichever side of theirs; oncoming ones are dropped by ``maps.tidy``)."""
    out = []
    for side in ("left", "right"):
        counts: dict[str, int] = {}
        for seg in rec.get(f"{side}_lane_divider_segments") or []:
            for other, _ in lm.divider.get(seg["node_token"], []):
                if other != rec["token"]:
                    counts[other] = counts.get(other, 0) + 1
        out.append({o for o, n in counts.items() if n >= 2})
    return out[0], out[1]


_MAPS: dict[tuple[str, str], LocationMap] = {}
