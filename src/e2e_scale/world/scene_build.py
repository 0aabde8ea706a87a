"""The scene builder: road surface, markings, verges and roadside clutter of a trajdata VectorMap.

Lanes are resampled every STEP_M and turned into ground rings (road, markings, kerbs, sidewalks, grass)
and clutter parts (facades, houses, trees, guard rails, noise barriers) by road type; clutter is placed
from a seeded generator and never stands on a road or on other clutter.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree
from trajdata.maps.vec_map import VectorMap
from trajdata.maps.vec_map_elements import Polyline, RoadLane

from e2e_scale.geo.odd_classes import ROAD_TYPES
from e2e_scale.world.palette import _FACADES, _HOUSES
from e2e_scale.world.rings import (
    _DASH_IDX,
    RING,
    SECTIONS,
    STEP_M,
    _Builder,
    _strip_rings,
    _valid_polys,
)

log = logging.getLogger(__name__)

DEFAULT_HALF_WIDTH_M = 1.75  # half lane width where a lane has no edges [m]


def build_geometry(
    vec_map: VectorMap, road_types: Mapping[str, str], seed: int = 0
) -> tuple[_Builder, list[_Lane]]:
    """The rings and clutter parts of a map, and its resampled lanes; lanes missing from road_types count
    as urban."""
    rng = np.random.default_rng(seed)
    raw = list(vec_map.lanes)
    missing = 0
    lanes: list[_Lane] = []
    for lane in raw:
        rt = road_types.get(str(lane.id))
        if rt is None:
            missing += 1
            rt = "urban"
        elif rt not in ROAD_TYPES:
            raise ValueError(f"lane {lane.id}: unknown road type {rt!r}")
        pl = _prepare_lane(len(lanes), lane, rt)
        if pl is not None:
            lanes.append(pl)
    if missing:
        log.debug("%d lanes without a road type, drawn as urban", missing)
    by_id = {ln.lane_id: ln.idx for ln in lanes}
    raw_by_id = {str(lane.id): lane for lane in raw}
    for ln in lanes:
        lane = raw_by_id[ln.lane_id]
        rel = set()
        for attr in ("next_lanes", "prev_lanes", "adj_lanes_left", "adj_lanes_right"):
            rel |= {by_id[x] for x in (getattr(lane, attr, None) or ()) if x in by_id}
        ln.related = rel
    b = _Builder()
    if lanes:
        _build(lanes, b, rng)
    return b, lanes


def _polyline_xy(poly: Polyline | None) -> np.ndarray | None:
    if poly is None:
        return None
    pts = np.asarray(poly.points, dtype=np.float64)
    return pts[:, :2] if len(pts) else None


def _left_normals(xy: np.ndarray) -> np.ndarray:
    """Unit normals pointing left of the direction of travel along a polyline."""
    d = np.gradient(xy, axis=0) if len(xy) > 1 else np.array([[1.0, 0.0]])
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


def _resample_to(xy: np.ndarray, n: int) -> np.ndarray:
    """A polyline resampled to n vertices evenly spaced in arclength."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


@dataclass
class _Lane:
    """A lane resampled every STEP_M: centre, edges, left normals, arclength."""

    idx: int
    lane_id: str
    road_type: str
    c: np.ndarray
    left: np.ndarray
    right: np.ndarray
    n: np.ndarray
    s: np.ndarray
    left_adj: bool
    right_adj: bool
    related: set[int]


def _prepare_lane(idx: int, lane: RoadLane, road_type: str) -> _Lane | None:
    c = _polyline_xy(lane.center)
    if c is None or len(c) < 2:
        return None
    left = _polyline_xy(getattr(lane, "left_edge", None))
    right = _polyline_xy(getattr(lane, "right_edge", None))
    n0 = _left_normals(c)
    left = c + n0 * DEFAULT_HALF_WIDTH_M if left is None else left
    right = c - n0 * DEFAULT_HALF_WIDTH_M if right is None else right
    if len(left) != len(c):
        left = _resample_to(left, len(c))
    if len(right) != len(c):
        right = _resample_to(right, len(c))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-6])
    c, left, right, s = c[keep], left[keep], right[keep], s[keep]
    if len(c) < 2 or s[-1] < 0.05:
        return None
    m = max(2, math.ceil(s[-1] / STEP_M) + 1)
    t = np.linspace(0.0, s[-1], m)

    def interp(a: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, s, a[:, 0]), np.interp(t, s, a[:, 1])], axis=1)

    cc = interp(c)
    return _Lane(
        idx=idx,
        lane_id=str(lane.id),
        road_type=road_type,
        c=cc,
        left=interp(left),
        right=interp(right),
        n=_left_normals(cc),
        s=t,
        left_adj=bool(getattr(lane, "adj_lanes_left", None)),
        right_adj=bool(getattr(lane, "adj_lanes_right", None)),
        related=set(),
    )


def _interp_at(lane_s: np.ndarray, xy: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, lane_s, xy[:, 0]), np.interp(s, lane_s, xy[:, 1])], axis=-1)


_DASH = {"motorway": (6.0, 12.0), "urban": (3.0, 6.0), "residential": (3.0, 6.0), "rural": (4.0, 8.0)}
_LINE_W = {"motorway": 0.18, "urban": 0.14, "residential": 0.12, "rural": 0.14}
# strips outside a road edge: (class, from, to) distance from the edge outwards [m]
_VERGES = {
    "urban": (("kerb", 0.0, 0.25), ("sidewalk", 0.25, 3.5)),
    "residential": (("kerb", 0.0, 0.2), ("sidewalk", 0.2, 2.0), ("grass", 2.0, 4.5)),
    "rural": (("grass", 0.0, 4.0),),
    "motorway": (("shoulder", 0.0, 2.5), ("grass", 2.5, 7.0)),
}


def _wall_planes(at: np.ndarray, out: np.ndarray, front_at: np.ndarray, front_out: np.ndarray) -> np.ndarray:
    """Back-face planes of a side wall at ``at`` facing ``out`` of a building whose facade at ``front_at``
    faces ``front_out``: the wall is culled while the camera is behind it and in front of the facade."""
    fo = front_out
    return np.array([[out[0], out[1], float(out @ at)], [fo[0], fo[1], float(fo @ front_at)]])


def _build(lanes: list[_Lane], b: _Builder, rng: np.random.Generator) -> None:
    """Road surface, markings, verges and clutter of all lanes."""
    lane_polys = _valid_polys([np.concatenate([ln.left, ln.right[::-1]]) for ln in lanes])
    junction = _junction_lanes(lanes, lane_polys)
    shared_left, shared_right = _shared_sides(lanes)
    for ln in lanes:
        b.ground(_strip_rings(ln.left, ln.right), "road")
    occupied = _Occupancy(lane_polys)
    for ln in lanes:
        if junction[ln.idx]:
            continue
        _markings(ln, b, shared_left[ln.idx], shared_right[ln.idx])
        for side, shared in (("right", shared_right[ln.idx]), ("left", shared_left[ln.idx])):
            has_adj = ln.right_adj if side == "right" else ln.left_adj
            if has_adj:
                continue
            if shared >= 0:
                if ln.road_type == "motorway" and side == "left" and ln.idx < shared:
                    _rail(b, ln.left, np.zeros(len(ln.c)), 0.45, 0.8, "rail")
                continue
            _roadside(ln, side, b, rng, occupied)


def _junction_lanes(lanes: list[_Lane], polys: np.ndarray) -> np.ndarray:
    """Short lanes overlapping unrelated lanes: junction connectors, drawn without markings or verges."""
    out = np.zeros(len(lanes), dtype=bool)
    if len(lanes) < 2:
        return out
    tree = shapely.STRtree(polys)
    i, j = tree.query(polys, predicate="intersects")
    m = i != j
    i, j = i[m], j[m]
    if len(i) == 0:
        return out
    area = shapely.area(shapely.intersection(polys[i], polys[j]))
    for a, bb, ar in zip(i.tolist(), j.tolist(), area.tolist(), strict=True):
        if ar > 0.5 and bb not in lanes[a].related and lanes[a].s[-1] < 60.0:
            out[a] = True
    return out


def _shared_sides(lanes: list[_Lane]) -> tuple[np.ndarray, np.ndarray]:
    """For each lane side: the index of an unrelated lane whose edge runs along it (e.g. the oncoming
    lane behind a centre line), or -1 where the side is a road edge."""
    pts = np.concatenate([np.concatenate([ln.left, ln.right]) for ln in lanes])
    owner = np.concatenate([np.full(2 * len(ln.c), ln.idx) for ln in lanes])
    tree = cKDTree(pts)
    out = []
    for side in ("left", "right"):
        res = np.full(len(lanes), -1, dtype=np.int64)
        q = np.concatenate([getattr(ln, side) for ln in lanes])
        q_owner = np.concatenate([np.full(len(ln.c), ln.idx) for ln in lanes])
        dist, nb = tree.query(q, k=8, distance_upper_bound=0.6 * STEP_M)
        valid = np.isfinite(dist)
        nb_owner = np.where(valid, owner[np.minimum(nb, len(owner) - 1)], -1)
        other = valid & (nb_owner != q_owner[:, None])
        first = np.where(other.any(axis=1), nb_owner[np.arange(len(q)), np.argmax(other, axis=1)], -1)
        start = 0
        for ln in lanes:
            f = first[start : start + len(ln.c)]
            start += len(ln.c)
            f = f[f >= 0]
            f = f[[x not in ln.related for x in f.tolist()]] if len(f) else f
            if len(f) > 0.5 * len(ln.c):
                vals, counts = np.unique(f, return_counts=True)
                res[ln.idx] = int(vals[np.argmax(counts)])
        out.append(res)
    return out[0], out[1]


def _markings(ln: _Lane, b: _Builder, shared_left: int, shared_right: int) -> None:
    """Dashed lines towards same-direction neighbours (drawn from the right side only, once per pair),
    solid lines inset on sides without one."""
    w = _LINE_W[ln.road_type]
    n = ln.n
    if ln.right_adj:
        dash, gap = _DASH[ln.road_type]
        period = dash + gap
        length = ln.s[-1]
        starts = np.arange(gap / 2.0, length, period)
        ends = np.minimum(starts + dash, length)
        ok = ends - starts > 0.3
        starts, ends = starts[ok], ends[ok]
        if len(starts):
            s2 = np.stack([starts, ends], axis=1)  # (D, 2)
            e = _interp_at(ln.s, ln.right, s2)  # (D, 2, 2)
            nn = _interp_at(ln.s, n, s2)
            nn = nn / np.maximum(np.linalg.norm(nn, axis=-1, keepdims=True), 1e-9)
            a = e + nn * (w / 2.0)
            bq = e - nn * (w / 2.0)
            quads = np.concatenate([a, bq[:, ::-1]], axis=1)  # (D, 4, 2)
            b.ground(quads[:, _DASH_IDX], "marking")
    else:
        inset = 0.3 if shared_right < 0 else 0.08
        b.ground(_strip_rings(ln.right + n * (inset + w), ln.right + n * inset), "marking")
    if not ln.left_adj:
        inset = 0.3 if shared_left < 0 else 0.08
        b.ground(_strip_rings(ln.left - n * inset, ln.left - n * (inset + w)), "marking")


class _Occupancy:
    """Footprints already taken by roads and clutter, so that clutter never stands on a road or overlaps."""

    def __init__(self, lane_polys: np.ndarray) -> None:
        self.roads = shapely.STRtree(shapely.buffer(lane_polys, 0.5))
        self.cells: dict[tuple[int, int], list[shapely.Geometry]] = defaultdict(list)

    def free(self, fp: shapely.Geometry) -> bool:
        if len(self.roads.query(fp, predicate="intersects")):
            return False
        x0, y0, x1, y1 = fp.bounds
        for cx in range(math.floor(x0 / 20.0), math.floor(x1 / 20.0) + 1):
            for cy in range(math.floor(y0 / 20.0), math.floor(y1 / 20.0) + 1):
                if any(fp.intersects(o) for o in self.cells[(cx, cy)]):
                    return False
        return True

    def take(self, fp: shapely.Geometry) -> None:
        x0, y0, x1, y1 = fp.bounds
        for cx in range(math.floor(x0 / 20.0), math.floor(x1 / 20.0) + 1):
            for cy in range(math.floor(y0 / 20.0), math.floor(y1 / 20.0) + 1):
                self.cells[(cx, cy)].append(fp)


def _rail(
    b: _Builder,
    edge: np.ndarray,
    offset: np.ndarray,
    z0: float,
    z1: float,
    cls: str,
    outward: np.ndarray | None = None,
) -> None:
    """A vertical ribbon (guard rail, noise barrier) along a polyline offset outwards, in chunks."""
    q = edge if outward is None else edge + outward * offset[:, None]
    for ring in _strip_rings(q, q):
        bottom, top = ring[:SECTIONS], ring[SECTIONS:]
        pts = np.concatenate(
            [np.c_[bottom, np.full(SECTIONS, z0)], np.c_[top, np.full(SECTIONS, z1)]], axis=0
        )
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        b.part(pts, cls, (lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0))


@dataclass
class _Edge:
    """A road edge that clutter is placed along: its lane, points, outward normals and what is taken."""

    ln: _Lane
    edge: np.ndarray
    out_n: np.ndarray
    b: _Builder
    rng: np.random.Generator
    occ: _Occupancy

    def frame(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """The edge point at arclength s and the unit outward normal there."""
        p = _interp_at(self.ln.s, self.edge, np.array(s))
        nn = _interp_at(self.ln.s, self.out_n, np.array(s))
        return p, nn / max(float(np.linalg.norm(nn)), 1e-9)


def _roadside(ln: _Lane, side: str, b: _Builder, rng: np.random.Generator, occ: _Occupancy) -> None:
    """Verges along a road edge and the clutter of the lane's road type beyond them."""
    edge = ln.right if side == "right" else ln.left
    out_n = -ln.n if side == "right" else ln.n
    road = _Edge(ln, edge, out_n, b, rng, occ)
    for cls, d0, d1 in _VERGES[ln.road_type]:
        b.ground(_strip_rings(edge + out_n * d0, edge + out_n * d1), cls)
    verge = _VERGES[ln.road_type][-1][2]
    rt = ln.road_type
    if rt == "motorway":
        off = _VERGES["motorway"][0][2] + 0.6
        _rail(b, edge, np.full(len(edge), off), 0.45, 0.8, "rail", out_n)
        if rng.random() < 0.4:
            _rail(
                b, edge, np.full(len(edge), verge - 1.0), 0.0, float(rng.uniform(3.0, 4.5)), "barrier", out_n
            )
        else:
            _trees(road, verge + 1.0, spacing=(10.0, 30.0))
    elif rt == "urban":
        _buildings(road, verge + 0.3, houses=False)
    elif rt == "residential":
        _buildings(road, verge + 1.5, houses=True)
        _trees(road, 0.6 * verge, spacing=(18.0, 45.0), small=True)
    else:
        _trees(road, verge + 1.0, spacing=(5.0, 18.0))


def _trees(road: _Edge, setback: float, spacing: tuple[float, float], small: bool = False) -> None:
    """Trees (a trunk bar and a crown disc, both billboards) every ``spacing`` [m] beyond ``setback``."""
    b, rng, occ = road.b, road.rng, road.occ
    s = float(rng.uniform(0.0, spacing[1]))
    while s < road.ln.s[-1]:
        p, nn = road.frame(s)
        crown = float(rng.uniform(1.2, 2.2) if small else rng.uniform(1.6, 3.4))
        pos = p + nn * (setback + crown + float(rng.uniform(0.0, 4.0)))
        fp = shapely.Point(pos).buffer(crown * 0.8, quad_segs=2)
        if occ.free(fp):
            occ.take(fp)
            trunk_h = float(rng.uniform(1.2, 2.8))
            height = trunk_h + 1.6 * crown
            anchor = np.array([pos[0], pos[1], height / 2.0])
            rad = math.hypot(crown, height / 2.0)
            base = np.array([pos[0], pos[1], 0.0])
            top = np.array([pos[0], pos[1], trunk_h + 0.3 * crown])
            b.part(np.stack([base, base, top, top]), "trunk", anchor, rad, bb=(2, 0.35 + 0.05 * crown, 1.0))
            cc = np.array([pos[0], pos[1], trunk_h + crown])
            b.part(
                np.repeat(cc[None], RING, axis=0),
                f"crown{int(rng.integers(3))}",
                anchor,
                rad,
                bb=(1, crown, crown * 1.1),
            )
        s += float(rng.uniform(*spacing))


def _buildings(road: _Edge, setback: float, houses: bool) -> None:
    """Urban facades (tall, contiguous, windows by floor) or residential houses (small, gable roofs)."""
    ln, b, rng, occ = road.ln, road.b, road.rng, road.occ
    s = float(rng.uniform(0.0, 6.0))
    while s < ln.s[-1] - 4.0:
        if houses:
            width, depth = float(rng.uniform(8.0, 13.0)), float(rng.uniform(8.0, 11.0))
            height, gap = float(rng.uniform(3.0, 6.0)), float(rng.uniform(5.0, 12.0))
            back = setback + float(rng.uniform(1.0, 5.0))
        else:
            width, depth = float(rng.uniform(12.0, 30.0)), float(rng.uniform(12.0, 18.0))
            height, gap = float(rng.uniform(9.0, 24.0)), float(rng.choice([0.5, 0.5, 2.0, 6.0]))
            back = setback + float(rng.uniform(0.0, 1.5))
        e = min(s + width, float(ln.s[-1]))
        if e - s < 5.0:
            break
        p0, n0 = road.frame(s)
        p1, n1 = road.frame(e)
        f0, f1 = p0 + n0 * back, p1 + n1 * back
        u = f1 - f0
        wlen = float(np.linalg.norm(u))
        if wlen < 4.0:
            s = e + gap
            continue
        u /= wlen
        nb = np.array([u[1], -u[0]])
        if np.dot(nb, n0 + n1) < 0:
            nb = -nb
        b0, b1 = f0 + nb * depth, f1 + nb * depth
        fp = shapely.Polygon([f0, f1, b1, b0])
        if occ.free(fp):
            occ.take(fp)
            _building_parts(b, rng, f0, f1, b0, b1, nb, height, houses)
        s = e + gap


def _building_parts(
    b: _Builder,
    rng: np.random.Generator,
    f0: np.ndarray,
    f1: np.ndarray,
    b0: np.ndarray,
    b1: np.ndarray,
    nb: np.ndarray,
    height: float,
    houses: bool,
) -> None:
    def v(p: np.ndarray, z: float) -> np.ndarray:
        return np.array([p[0], p[1], z])

    centre = (f0 + f1 + b0 + b1) / 4.0
    roof_h = float(rng.uniform(2.0, 3.5)) if houses else 0.0
    top = height + roof_h
    anchor = np.array([centre[0], centre[1], top / 2.0])
    rad = float(math.hypot(np.linalg.norm(b1 - f0) / 2.0, top / 2.0))
    k = int(rng.integers(len(_HOUSES) if houses else len(_FACADES)))
    wall = f"house{k}" if houses else f"facade{k}"
    depth = float(np.linalg.norm(b0 - f0))
    m0, m1 = f0 + nb * depth / 2.0, f1 + nb * depth / 2.0
    along = (f1 - f0) / max(float(np.linalg.norm(f1 - f0)), 1e-9)
    # side walls first: the facade hides the far one. Seen from the street, a side wall facing away is
    # hidden by the facade, the roof and the other side wall (same colour), so it is culled then.
    for fa, ba, ma, out in ((f0, b0, m0, -along), (f1, b1, m1, along)):
        pts = [v(fa, 0.0), v(ba, 0.0), v(ba, height)]
        if houses:
            pts.append(v(ma, top))
        pts.append(v(fa, height))
        b.part(np.stack(pts), f"{wall}_side", anchor, rad, cull=_wall_planes(fa, out, f0, -nb))
    b.part(np.stack([v(f0, 0.0), v(f1, 0.0), v(f1, height), v(f0, height)]), wall, anchor, rad)
    u = f1 - f0
    wlen = float(np.linalg.norm(u))
    a0, a1 = f0 + u * (0.8 / wlen), f1 - u * (0.8 / wlen)
    if houses:
        b.part(np.stack([v(a0, 1.0), v(a1, 1.0), v(a1, 2.2), v(a0, 2.2)]), "window", anchor, rad, lod=1)
        b.part(
            np.stack([v(f0, height), v(f1, height), v(m1, top), v(m0, top)]),
            f"roof{rng.integers(3)}",
            anchor,
            rad,
        )
    else:
        b.part(np.stack([v(a0, 0.4), v(a1, 0.4), v(a1, 2.6), v(a0, 2.6)]), "window", anchor, rad, lod=1)
        z = 4.0
        while z + 1.6 < height - 0.5:
            b.part(
                np.stack([v(a0, z), v(a1, z), v(a1, z + 1.4), v(a0, z + 1.4)]), "window", anchor, rad, lod=1
            )
            z += 3.2
