"""Road networks of the synthetic world: districts of lanes, and their trajdata VectorMap.

Lanes of one road segment share their vertex sampling (vertex i of every lane lies on the same
cross-section), so a lane change can blend two neighbour centre lines index by index.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

LANE_WIDTH_M = 3.5
MAX_VERTEX_SPACING_M = 1.0  # trajdata's lane look-ups use centre-line vertices only
REFERENCE_SPACING_M = 0.9  # reference lines: offset lanes on the outside of curves stay within 1 m


@dataclass
class Lane:
    id: str
    center: np.ndarray  # (N, 2) map frame [m]
    left: np.ndarray  # (N, 2) left edge
    right: np.ndarray  # (N, 2) right edge
    road_type: str
    speed_limit_mps: float
    district: str
    next: list[str] = field(default_factory=list)
    prev: list[str] = field(default_factory=list)
    left_neighbor: str | None = None  # same-direction lane on the left
    right_neighbor: str | None = None
    turn: str | None = None  # "left" / "right" for intersection connectors that turn

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.center, axis=0), axis=1).sum())


@dataclass
class District:
    """A connected piece of road network; sessions of one district overlap in space."""

    name: str
    road_type: str
    lane_ids: list[str]
    entry_lanes: list[str]  # lanes a session may start on (not connectors)


@dataclass
class Network:
    lanes: dict[str, Lane] = field(default_factory=dict)
    districts: dict[str, District] = field(default_factory=dict)

    def add(self, lane: Lane) -> None:
        self.lanes[lane.id] = lane

    def connect(self, a: str, b: str) -> None:
        self.lanes[a].next.append(b)
        self.lanes[b].prev.append(a)


def resample_polyline(
    points: np.ndarray, spacing: float = REFERENCE_SPACING_M, closed: bool = False
) -> np.ndarray:
    """Resample a polyline at equal arc length, no more than ``spacing`` apart."""
    pts = np.vstack([points, points[:1]]) if closed else points
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    s_new = np.linspace(0.0, s[-1], n)
    out = np.stack([np.interp(s_new, s, pts[:, 0]), np.interp(s_new, s, pts[:, 1])], axis=1)
    return out[:-1] if closed else out


def left_normals(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """Unit normals pointing to the left of the travel direction at each vertex."""
    if closed:
        tangent = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    else:
        tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def add_road(
    net: Network,
    ref: np.ndarray,
    normals: np.ndarray,
    lanes_per_direction: int,
    road_type: str,
    speed_limit_mps: float,
    district: str,
    prefix: str,
) -> tuple[list[str], list[str]]:
    """Add a two-way road along ``ref``; forward lanes drive along it on its right, backward on its left.

    Returns (forward, backward) lane ids ordered from the centre line outwards.
    """
    fwd, bwd = [], []
    w = LANE_WIDTH_M
    for k in range(lanes_per_direction):
        # forward lane k: right of the reference line, in its direction
        center = ref - normals * (k + 0.5) * w
        lane = Lane(
            f"{prefix}f{k}",
            center,
            ref - normals * k * w,
            ref - normals * (k + 1) * w,
            road_type,
            speed_limit_mps,
            district,
        )
        net.add(lane)
        fwd.append(lane.id)
        # backward lane k: left of the reference line, against its direction
        center_b = (ref + normals * (k + 0.5) * w)[::-1]
        lane_b = Lane(
            f"{prefix}b{k}",
            center_b,
            (ref + normals * k * w)[::-1],
            (ref + normals * (k + 1) * w)[::-1],
            road_type,
            speed_limit_mps,
            district,
        )
        net.add(lane_b)
        bwd.append(lane_b.id)
    for ids in (fwd, bwd):
        for k in range(len(ids) - 1):  # inner lane k's right neighbour is lane k+1, same direction
            net.lanes[ids[k]].right_neighbor = ids[k + 1]
            net.lanes[ids[k + 1]].left_neighbor = ids[k]
    return fwd, bwd


def _heading(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def connector_curve(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Cubic Hermite curve from p0 (direction d0) to p1 (direction d1), vertices ≤ 1 m apart."""
    chord = float(np.linalg.norm(p1 - p0))
    n = max(3, int(np.ceil(chord * 1.7)) + 2)
    t = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    curve = h00 * p0 + h10 * d0 * chord + h01 * p1 + h11 * d1 * chord
    return resample_polyline(curve)


def add_connector(net: Network, a: str, b: str, turn: str | None, lane_id: str) -> None:
    """A lane inside an intersection from the end of lane ``a`` to the start of lane ``b``."""
    la, lb = net.lanes[a], net.lanes[b]
    d0 = la.center[-1] - la.center[-2]
    d1 = lb.center[1] - lb.center[0]
    center = connector_curve(la.center[-1], d0 / np.linalg.norm(d0), lb.center[0], d1 / np.linalg.norm(d1))
    normals = left_normals(center)
    half = LANE_WIDTH_M / 2
    net.add(
        Lane(
            lane_id,
            center,
            center + normals * half,
            center - normals * half,
            la.road_type,
            min(la.speed_limit_mps, lb.speed_limit_mps),
            la.district,
            turn=turn,
        )
    )
    net.connect(a, lane_id)
    net.connect(lane_id, b)


def add_grid_district(
    net: Network,
    name: str,
    origin: np.ndarray,
    nx: int,
    ny: int,
    spacing_m: float,
    lanes_per_direction: int,
    road_type: str,
    speed_limit_mps: float,
    rotation_rad: float,
) -> District:
    """A street grid: two-way roads between nodes, intersections with straight, left and right turns."""
    rot = np.array(
        [[np.cos(rotation_rad), -np.sin(rotation_rad)], [np.sin(rotation_rad), np.cos(rotation_rad)]]
    )
    nodes = {
        (i, j): origin + rot @ np.array([i * spacing_m, j * spacing_m]) for i in range(nx) for j in range(ny)
    }
    trim = lanes_per_direction * LANE_WIDTH_M + 4.0  # half-size of an intersection box [m]
    incoming: dict[tuple[int, int], list[tuple[float, list[str]]]] = defaultdict(list)
    outgoing: dict[tuple[int, int], list[tuple[float, list[str]]]] = defaultdict(list)
    lane_ids: list[str] = []
    edges = [((i, j), (i + 1, j)) for i in range(nx - 1) for j in range(ny)]
    edges += [((i, j), (i, j + 1)) for i in range(nx) for j in range(ny - 1)]
    for r, (a, b) in enumerate(edges):
        pa, pb = nodes[a], nodes[b]
        d = (pb - pa) / np.linalg.norm(pb - pa)
        ref = resample_polyline(np.stack([pa + d * trim, pb - d * trim]))
        normals = np.repeat(np.array([[-d[1], d[0]]]), len(ref), axis=0)
        fwd, bwd = add_road(
            net, ref, normals, lanes_per_direction, road_type, speed_limit_mps, name, f"{name}:r{r}"
        )
        lane_ids += fwd + bwd
        h = _heading(d)
        incoming[b].append((h, fwd))
        outgoing[a].append((h, fwd))
        incoming[a].append((_wrap(h + np.pi), bwd))
        outgoing[b].append((_wrap(h + np.pi), bwd))
    for node in nodes:
        for ai, (h_in, in_lanes) in enumerate(incoming[node]):
            for ao, (h_out, out_lanes) in enumerate(outgoing[node]):
                delta = _wrap(h_out - h_in)
                tag = f"{name}:n{node[0]}_{node[1]}_{ai}{ao}"
                if abs(delta) < np.radians(30):
                    for k in range(min(len(in_lanes), len(out_lanes))):
                        add_connector(net, in_lanes[k], out_lanes[k], None, f"{tag}s{k}")
                        lane_ids.append(f"{tag}s{k}")
                elif np.radians(30) <= delta < np.radians(150):
                    add_connector(net, in_lanes[0], out_lanes[0], "left", f"{tag}l")
                    lane_ids.append(f"{tag}l")
                elif -np.radians(150) < delta <= -np.radians(30):
                    add_connector(net, in_lanes[-1], out_lanes[-1], "right", f"{tag}r")
                    lane_ids.append(f"{tag}r")
            # a lane the rules above left without a way out (e.g. the outer lane at a corner that only
            # turns left) may take every turn there is, so no lane is a dead end
            for k, lane_id in enumerate(in_lanes):
                if net.lanes[lane_id].next:
                    continue
                for ao, (h_out, out_lanes) in enumerate(outgoing[node]):
                    delta = _wrap(h_out - h_in)
                    if abs(delta) < np.radians(150):
                        turn = None if abs(delta) < np.radians(30) else ("left" if delta > 0 else "right")
                        conn = f"{name}:n{node[0]}_{node[1]}_{ai}{ao}x{k}"
                        add_connector(net, lane_id, out_lanes[min(k, len(out_lanes) - 1)], turn, conn)
                        lane_ids.append(conn)
    entry = [lid for lid in lane_ids if net.lanes[lid].turn is None and ":n" not in lid]
    district = District(name, road_type, lane_ids, entry)
    net.districts[name] = district
    return district


def ring_reference(
    center: np.ndarray, radius_m: float, wobble: float, rng: np.random.Generator
) -> np.ndarray:
    """A closed, smoothly curving loop (a ring road) sampled ≤ 1 m apart."""
    theta = np.linspace(0.0, 2 * np.pi, 4096, endpoint=False)
    r = np.ones_like(theta)
    for k in (2, 3, 5, 7):
        r += wobble / k * rng.uniform(0.3, 1.0) * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
    pts = center + radius_m * np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
    return resample_polyline(pts, closed=True)


def add_ring_district(
    net: Network,
    name: str,
    center: np.ndarray,
    radius_m: float,
    wobble: float,
    lanes_per_direction: int,
    road_type: str,
    speed_limit_mps: float,
    segment_m: float,
    rng: np.random.Generator,
) -> District:
    """A ring road cut into segments: motorways (several lanes) and rural roads (one lane each way)."""
    ref = ring_reference(center, radius_m, wobble, rng)
    normals = left_normals(ref, closed=True)
    n_seg = max(3, int(len(ref) // segment_m))
    bounds = np.linspace(0, len(ref), n_seg + 1).astype(int)
    segments = []
    lane_ids: list[str] = []
    for s in range(n_seg):
        idx = np.arange(bounds[s], bounds[s + 1] + 1) % len(ref)  # segments share their end vertex
        fwd, bwd = add_road(
            net, ref[idx], normals[idx], lanes_per_direction, road_type, speed_limit_mps, name, f"{name}:s{s}"
        )
        segments.append((fwd, bwd))
        lane_ids += fwd + bwd
    for s in range(n_seg):
        (f0, b0), (f1, b1) = segments[s], segments[(s + 1) % n_seg]
        for k in range(lanes_per_direction):
            net.connect(f0[k], f1[k])
            net.connect(b1[k], b0[k])
    district = District(name, road_type, lane_ids, list(lane_ids))
    net.districts[name] = district
    return district


def _with_heading(center: np.ndarray) -> np.ndarray:
    """(N, 4) x, y, z, heading: trajdata's circular-mean heading per lane is slow, this is equivalent here."""
    heading = np.arctan2(*np.gradient(center, axis=0).T[::-1])
    return np.column_stack([center, np.zeros(len(center)), heading])


def road_lane(
    lane_id: str,
    center: np.ndarray,
    left: np.ndarray | None = None,
    right: np.ndarray | None = None,
    left_neighbors: Iterable[str] = (),
    right_neighbors: Iterable[str] = (),
    next_lanes: Iterable[str] = (),
    prev_lanes: Iterable[str] = (),
):
    """A trajdata RoadLane from a centre line; edges default to half a lane width either side."""
    from trajdata.maps.vec_map_elements import Polyline, RoadLane

    if left is None or right is None:
        normals = left_normals(center) * (LANE_WIDTH_M / 2)
        left, right = center + normals, center - normals
    return RoadLane(
        lane_id,
        Polyline(_with_heading(center)),
        Polyline(np.asarray(left, dtype=float).copy()),
        Polyline(np.asarray(right, dtype=float).copy()),
        adj_lanes_left=set(left_neighbors),
        adj_lanes_right=set(right_neighbors),
        next_lanes=set(next_lanes),
        prev_lanes=set(prev_lanes),
    )


def to_vector_map(net: Network, map_id: str):
    """The network as a trajdata VectorMap (lanes with centre lines, edges, successors, neighbours)."""
    from trajdata.maps.vec_map import VectorMap
    from trajdata.maps.vec_map_elements import MapElementType

    elements: dict = defaultdict(dict)
    lo = np.full(2, np.inf)
    hi = np.full(2, -np.inf)
    for lane in net.lanes.values():
        elements[MapElementType.ROAD_LANE][lane.id] = road_lane(
            lane.id,
            lane.center,
            lane.left,
            lane.right,
            left_neighbors=[lane.left_neighbor] if lane.left_neighbor else [],
            right_neighbors=[lane.right_neighbor] if lane.right_neighbor else [],
            next_lanes=lane.next,
            prev_lanes=lane.prev,
        )
        lo = np.minimum(lo, lane.center.min(axis=0) - LANE_WIDTH_M)
        hi = np.maximum(hi, lane.center.max(axis=0) + LANE_WIDTH_M)
    extent = np.array([lo[0], lo[1], 0.0, hi[0], hi[1], 0.0])
    return VectorMap(map_id, extent=extent, elements=elements)
