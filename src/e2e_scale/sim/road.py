"""The road the ego must stay on: the drivable area (union of lane polygons) and the route it follows.

A failure is any footprint corner outside the union of *all* the map's lane polygons (drifting into the
neighbour lane is not a failure; leaving the road is). The route is the chain of lane centre lines a
scenario drives; resets after a failure and the oracle planner both use it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import shapely
from scipy.spatial import cKDTree

from e2e_scale.errors import UserError

_SEAM_M = 0.05  # lane polygons are grown by this before the union so shared edges leave no slivers [m]
MAX_GAP_M2 = 50.0  # holes in the union smaller than this are gaps between junction lanes, not off-road [m²]


def fill_gaps(geometry, max_area_m2: float):
    """The geometry with its holes smaller than ``max_area_m2`` filled.

    Inside a junction the lane polygons (incoming lanes, turn and straight connectors) leave small
    uncovered islands between them: the middle of the junction, not off the road. A car following a turn
    connector sweeps over them, so without this even a perfect driver "fails" at tight turns.
    """
    parts = getattr(geometry, "geoms", [geometry])
    out = []
    for poly in parts:
        if not isinstance(poly, shapely.Polygon):
            continue
        keep = [ring for ring in poly.interiors if shapely.Polygon(ring).area >= max_area_m2]
        out.append(shapely.Polygon(poly.exterior, keep))
    return shapely.union_all(out) if len(out) > 1 else (out[0] if out else geometry)


class DrivableArea:
    """Prepared union of lane polygons; ``contains`` tests many points in one vectorised call."""

    def __init__(self, polygons: Iterable[np.ndarray], name: str) -> None:
        polys = [shapely.Polygon(p) for p in polygons if len(p) >= 3]
        polys = [p if p.is_valid else shapely.make_valid(p) for p in polys]
        polys = [p for p in polys if not p.is_empty and p.area > 0]
        if not polys:
            raise UserError(f"closed-loop scenario {name}: the map has no drivable area (no lane polygon)")
        union = shapely.union_all(shapely.buffer(np.array(polys, dtype=object), _SEAM_M))
        self.geometry = fill_gaps(union, MAX_GAP_M2)
        shapely.prepare(self.geometry)
        self.name = name

    @classmethod
    def from_vector_map(cls, vec_map, name: str) -> DrivableArea:
        """Lane polygons from a trajdata VectorMap's left and right edges."""
        polys = []
        for lane in vec_map.lanes:
            if lane.left_edge is None or lane.right_edge is None:
                continue
            polys.append(np.vstack([lane.left_edge.xy, lane.right_edge.xy[::-1]]))
        return cls(polys, name)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(...,) bool for (..., 2) points: inside (or on the border of) the drivable area."""
        xy = np.asarray(xy, dtype=float)
        flat = xy.reshape(-1, 2)
        inside = shapely.intersects_xy(self.geometry, flat[:, 0], flat[:, 1])
        return np.asarray(inside).reshape(xy.shape[:-1])


class Route:
    """A lane-centre polyline with arc length, heading and the lane of every vertex."""

    def __init__(
        self, points: np.ndarray, lane_ids: list[str], turns: list[tuple[float, float, float]] | None = None
    ) -> None:
        self.turns = list(turns or [])  # (s_start, s_end, signed angle [deg], left positive) per turn
        self.speed_cap: np.ndarray | None = None  # (M,) comfortable speed at each vertex [m/s]; None: none
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
        self.points = np.asarray(points, dtype=float)[keep]
        self.lane_ids = [lid for lid, k in zip(lane_ids, keep, strict=True) if k]
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))])
        d = np.gradient(self.points, axis=0)
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        self._tree = cKDTree(self.points)

    def limit_speed(self, v_max: float, lateral_mps2: float, decel_mps2: float) -> None:
        """Cap the speed in curves (lateral acceleration) and brake for them in time (backward pass)."""
        d = np.gradient(self.points, axis=0)
        dd = np.gradient(d, axis=0)
        kappa = np.abs(d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0]) / np.maximum(np.hypot(*d.T) ** 3, 1e-9)
        kappa = np.convolve(kappa, np.ones(5) / 5, mode="same")
        v = np.minimum(v_max, np.sqrt(lateral_mps2 / np.maximum(kappa, 1e-9)))
        ds = np.diff(self.s)
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel_mps2 * ds[i]))
        self.speed_cap = v

    def speed_at(self, s: np.ndarray, v_max: float) -> np.ndarray:
        if self.speed_cap is None:
            return np.full(np.shape(s), float(v_max))
        return np.minimum(v_max, np.interp(s, self.s, self.speed_cap))

    def command(self, s: float, ahead_m: float) -> tuple[str, float, float]:
        """The navigation command at progress s: the next turn within ``ahead_m``, else lane keeping."""
        for start, end, angle in self.turns:
            if end > s and start - s <= ahead_m:
                return "turn", max(0.0, start - s), angle
        return "lane_keep", float("nan"), float("nan")

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def project(self, xy: np.ndarray) -> np.ndarray:
        """(N,) arc length of the route vertex nearest each (N, 2) point [m] (vertices are ≤ 1 m apart)."""
        _d, idx = self._tree.query(np.asarray(xy, dtype=float).reshape(-1, 2))
        return self.s[idx]

    def xy_at(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        return np.stack(
            [np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])], -1
        )

    def pose_at(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, heading on the centre line at arc length s."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        xy = self.xy_at(s)
        idx = np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1)
        return np.concatenate([xy, self.heading[idx][..., None]], axis=-1)


def lane_chain(lanes: dict, start: str, length_m: float) -> list[str]:
    """Lane ids from ``start`` following the first successor until the chain is ``length_m`` long."""
    chain, total, lid = [start], lanes[start].length, start
    while total < length_m:
        nxt = lanes[lid].next
        if not nxt:
            break
        lid = sorted(nxt)[0]
        chain.append(lid)
        total += lanes[lid].length
    return chain


def route_from_lanes(lanes: dict, chain: list[str]) -> Route:
    """The chain's centre lines as one route, with its turns (intersection connectors that turn)."""
    pts, ids, turns, s0 = [], [], [], 0.0
    for lid in chain:
        lane = lanes[lid]
        c = lane.center
        pts.append(c)
        ids += [lid] * len(c)
        if lane.turn:
            d0, d1 = c[1] - c[0], c[-1] - c[-2]
            angle = np.degrees(np.arctan2(d0[0] * d1[1] - d0[1] * d1[0], d0 @ d1))
            turns.append((s0, s0 + lane.length, float(angle)))
        s0 += lane.length
    return Route(np.concatenate(pts), ids, turns)
