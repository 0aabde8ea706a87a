"""nuScenes' map expansion for ``format=nuscenes``: a location's lanes and lane connectors (the devkit's
``NuScenesMap``) as one map of the location, with connectivity and divider-derived neighbours.

One map per location, built once per process and written once per import task: every scene of the
location references it. A crop per scene discretised and serialised the same lanes again for each scene
that crossed them (benchmarks/import.py's dense fixture: ~45 lanes a crop, 201 states a scene); the
location's map is the same in every task, however the scenes were cut over tasks and jobs, so a sharded
import equals the whole one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.importers.maps import Lane, lane_graph_stats, tidy

#: a lane polygon's width (area / centre length) outside this range is not trusted [m]; the default then
LANE_WIDTH_M = (2.0, 6.0, 3.5)


class LocationMap:
    """A location's map expansion, loaded once per process: the devkit's ``NuScenesMap``, each lane's and
    connector's polygon (for its width), and the location's lanes once built (:func:`location_lanes`)."""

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
        self.polygons = [
            np.array([nodes[t] for t in m.get("polygon", rec["polygon_token"])["exterior_node_tokens"]])
            for rec, _ in self.records
        ]
        #: resolution [m] -> the location's lanes and what building them dropped or repaired
        self.built: dict[float, tuple[list[Lane], dict[str, int]]] = {}
        # lane-divider nodes -> (lane, side) that reference them: lanes sharing a divider are neighbours
        self.divider: dict[str, list[tuple[str, str]]] = {}
        for rec in m.lane:
            for side in ("left", "right"):
                for seg in rec.get(f"{side}_lane_divider_segments") or []:
                    self.divider.setdefault(seg["node_token"], []).append((rec["token"], side))

    def center(self, i: int, resolution_m: float) -> np.ndarray:
        """Centre line [m] of record ``i`` (a lane or connector), from its arcline paths (the devkit's
        ``discretize_lane``, in arrays: :func:`discretize_lane`); its edges: :func:`offset_edges_many`."""
        token = self.records[i][0]["token"]
        pts = discretize_lane(self.nmap.arcline_path_3.get(token, []), resolution_m)[:, :2]
        if len(pts) > 1:
            pts = pts[np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-6])]
        return pts


def discretize_lane(lane: list[dict], resolution_m: float) -> np.ndarray:
    """(N, 3) poses (x, y, yaw) along a lane's arcline paths: the devkit's ``discretize_lane`` computed
    over arrays, the same poses to rounding (tests/test_import_nuscenes.py), ~70 % of building a map.

    It keeps the devkit's walk: a step enters at most one new segment, whose start is the devkit's own
    ``pose_at_length`` at that step."""
    from nuscenes.map_expansion.arcline_path_utils import (
        _get_lie_algebra,
        compute_segment_sign,
        pose_at_length,
    )

    out = []
    for path in lane:
        lengths = path["segment_length"]
        total = sum(lengths)
        n = int(max(math.ceil(total / resolution_m) + 1.5, 2))
        step = total / (n - 1)
        along = np.arange(n) * step
        first = int(np.argmax(along > lengths[0])) if (along > lengths[0]).any() else n
        later = np.flatnonzero((along > lengths[0] + lengths[1]) & (np.arange(n) > first))
        second = int(later[0]) if len(later) else n
        algebra = _get_lie_algebra(compute_segment_sign(path), path["radius"])
        poses = np.empty((n, 3))
        for g, (lo, hi) in enumerate(((0, first), (first, second), (second, n))):
            if lo >= hi:
                continue
            base = path["start_pose"] if lo == 0 else pose_at_length(path, float(along[lo]))
            t = along[lo:hi] - (0.0 if lo == 0 else along[lo])
            a0, a1, a2 = algebra[g]
            theta = a2 * t
            if abs(a2) < 1e-6:
                tx, ty = a0 * t, a1 * t
            else:
                c, s = np.cos(theta), np.sin(theta)
                tx, ty = (a1 * (c - 1.0) + a0 * s) / a2, (a0 * (1.0 - c) + a1 * s) / a2
            cb, sb = math.cos(base[2]), math.sin(base[2])
            poses[lo:hi, 0] = cb * tx - sb * ty + base[0]
            poses[lo:hi, 1] = sb * tx + cb * ty + base[1]
            poses[lo:hi, 2] = np.mod(base[2] + theta + math.pi, 2 * math.pi) - math.pi
        out.append(poses)
    return np.concatenate(out) if out else np.empty((0, 3))


def location_map(source: Path, location: str) -> LocationMap:
    """The location's map, loaded once per process."""
    key = (str(source), location)
    if key not in _MAPS:
        _MAPS[key] = LocationMap(source, location)
    return _MAPS[key]


def offset_edges_many(centers: list[np.ndarray], widths: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Left and right edges at half its width either side of each centre line of two or more points (the
    expansion's lane polygons have no left/right split, its connectors only a rough outline), a few
    hundred lanes a numpy pass (one line at a time, a city's thousands of lanes each paid a gradient and a
    normalisation of their own; tests/test_import_fastpaths.py keeps that code as the reference)."""
    from e2e_scale.labeling import graph
    from e2e_scale.passes import in_passes

    return in_passes(_offset_pass, list(centers), list(widths), limit=graph.PASS_POINTS)


def _offset_pass(centers: list[np.ndarray], widths: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    from e2e_scale.labeling.graph import row_gradients

    if not centers:
        return []
    counts = np.array([len(c) for c in centers])
    center, d = np.concatenate(centers), np.concatenate(row_gradients(centers))
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    half = np.repeat(np.asarray(widths, dtype=float) / 2, counts)[:, None]
    cuts = np.cumsum(counts)[:-1]
    return list(
        zip(np.split(center + half * normal, cuts), np.split(center - half * normal, cuts), strict=True)
    )


def lane_width(polygon: np.ndarray, center: np.ndarray) -> float:
    """A lane's mean width: its polygon's area over its centre line's length (the default where odd)."""
    x, y = polygon[:, 0], polygon[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    length = float(np.hypot(*np.diff(center, axis=0).T).sum())
    lo, hi, default = LANE_WIDTH_M
    w = area / length if length > 0 else default
    return w if lo <= w <= hi else default


def location_lanes(lm: LocationMap, resolution_m: float = 1.0) -> tuple[list[Lane], dict[str, int]]:
    """The location's car lanes and lane connectors with the connectivity layer's links and divider-derived
    neighbours, tidied (``maps.tidy``), and the counts of what was left out or repaired; built once per
    process and resolution (the scenes of a location share them)."""
    if resolution_m in lm.built:
        return lm.built[resolution_m]
    m = lm.nmap
    stats: dict[str, int] = {}

    def count(what: str, n: int = 1) -> None:
        if n:
            stats[what] = stats.get(what, 0) + int(n)

    lanes, bikes, built = [], set(), []
    for i, (rec, layer) in enumerate(lm.records):
        if layer == "lane" and rec.get("lane_type", "CAR") != "CAR":
            bikes.add(rec["token"])
            count("lanes_not_for_cars")
            continue
        center = lm.center(i, resolution_m)
        if len(center) < 2:
            count("lanes_without_arcline_path")
            continue
        built.append((i, center))
    widths = [lane_width(lm.polygons[i], center) for i, center in built]
    edges = offset_edges_many([center for _, center in built], widths)
    for (i, center), (left, right) in zip(built, edges, strict=True):
        rec, layer = lm.records[i]
        token = rec["token"]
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
    for k, v in {**lane_graph_stats(lanes), **tidy(lanes)}.items():
        count(k, v)
    lm.built[resolution_m] = (lanes, dict(sorted(stats.items())))
    return lm.built[resolution_m]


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
