"""Routes for the driver models (:mod:`e2e_scale.labeling.drivers`) on a lane graph: a four-arm junction,
the places drivers turn, drive straight through a junction or change lanes, the lanes driven before and
after them, and the path geometry a drive is built from (resampling, normals, blending onto a lane).

:func:`urban_intersection` builds a four-arm junction of two lanes each way (the layout of the CommonRoad,
AV2 and nuScenes intersections: turn connectors overlapping in the junction box, neighbours on the arms).
"""

from __future__ import annotations

import itertools

import numpy as np
import shapely

from e2e_scale.labeling import topology
from e2e_scale.labeling.graph import LaneGraph, build_lane_graph
from e2e_scale.labeling.params import LEFT, RIGHT

STEP_M = 0.5  # spacing of a drive's path before timing [m]
MIN_TURN_DEG = 35.0  # connectors turning more than this are the turns drivers take [deg]
MAX_STRAIGHT_DEG = 10.0  # connectors turning less than this are the straight ways through [deg]
LANE_W = 3.5  # lane width of the urban intersection [m]
ISOLATED_M = 15.0  # drivers cut or swing wide only where no other lane this close to a turn turns [m]


# ------------------------------------------------------------------------------------------- the map


def _arc(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int = 30) -> np.ndarray:
    """A cubic Bezier from ``p0`` heading ``h0`` to ``p1`` heading ``h1``."""
    k = 0.55 * np.linalg.norm(p1 - p0)
    c0 = p0 + k * np.array([np.cos(h0), np.sin(h0)])
    c1 = p1 - k * np.array([np.cos(h1), np.sin(h1)])
    u = np.linspace(0, 1, n)[:, None]
    return (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * c0 + 3 * (1 - u) * u**2 * c1 + u**3 * p1


def _record(lid: str, center: np.ndarray, **links) -> dict:
    d = np.gradient(center, axis=0)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
    rec = {"id": lid, "center": center, "left": center + 0.5 * LANE_W * n, "right": center - 0.5 * LANE_W * n}
    for k in ("next", "prev", "left_adj", "right_adj"):
        rec[k] = set(links.get(k, ()))
    return rec


def urban_intersection(box_m: float = 12.0, arm_m: float = 90.0) -> LaneGraph:
    """Four arms (east, north, west, south) of two lanes each way meeting in a junction box ``2 box_m``
    wide; from the right lane a right turn and a straight way, from the left lane a left turn and a
    straight way; the arms' lanes are each other's neighbours."""
    recs: dict[str, dict] = {}
    for arm in range(4):
        h_out = arm * np.pi / 2  # heading away from the centre
        u = np.array([np.cos(h_out), np.sin(h_out)])
        r = np.array([np.sin(h_out), -np.cos(h_out)])  # to the right, driving away
        s = np.linspace(box_m, box_m + arm_m, 40)[:, None]
        for k in (1, 2):  # 1: inner (left) lane, 2: outer (right) lane
            off = (k - 0.5) * LANE_W
            out = s * u + off * r
            recs[f"o{arm}{k}"] = _record(f"o{arm}{k}", out)
            recs[f"i{arm}{k}"] = _record(f"i{arm}{k}", (s * u - off * r)[::-1])
        recs[f"o{arm}1"]["right_adj"].add(f"o{arm}2")
        recs[f"o{arm}2"]["left_adj"].add(f"o{arm}1")
        recs[f"i{arm}1"]["right_adj"].add(f"i{arm}2")
        recs[f"i{arm}2"]["left_adj"].add(f"i{arm}1")
    for arm in range(4):
        h_in = arm * np.pi / 2 + np.pi  # heading of the incoming lanes
        for k, moves in ((1, ((2, 1, "L"), (0, 1, "S"))), (2, ((0, 2, "R"), (0, 2, "S")))):
            src = recs[f"i{arm}{k}"]
            for turn, lane_to, name in moves:
                if name == "L":
                    to = (arm + 3) % 4  # left of the incoming heading
                elif name == "R":
                    to = (arm + 1) % 4
                else:
                    to = (arm + 2) % 4
                dst = recs[f"o{to}{lane_to}"]
                p0, p1 = src["center"][-1], dst["center"][0]
                h1 = to * np.pi / 2
                cid = f"c{arm}{k}{name}"
                recs[cid] = _record(cid, _arc(p0, h_in, p1, h1), next={dst["id"]}, prev={src["id"]})
                src["next"].add(cid)
                dst["prev"].add(cid)
                del turn
    return build_lane_graph(list(recs.values()))


# --------------------------------------------------------------------------------------- the routes


def _straightest(g: LaneGraph, lanes: list[int]) -> int:
    return min(lanes, key=lambda la: abs(topology.turn_angle(g, la, 1.0)))


def lanes_before(g: LaneGraph, lane: int, metres: float) -> list[int]:
    """Lanes driven before ``lane`` over ``metres`` (the straightest way in)."""
    out, walked = [], 0.0
    while walked < metres and g.predecessors[lane]:
        lane = _straightest(g, g.predecessors[lane])
        if lane in out:
            break
        out.insert(0, lane)
        walked += g.lengths[lane]
    return out


def lanes_after(g: LaneGraph, lane: int, metres: float) -> list[int]:
    """Lanes driven after ``lane`` over ``metres`` (the straightest way on)."""
    out, walked = [], 0.0
    while walked < metres and g.successors[lane]:
        lane = _straightest(g, g.successors[lane])
        if lane in out:
            break
        out.append(lane)
        walked += g.lengths[lane]
    return out


def turn_connectors(g: LaneGraph, min_deg: float = MIN_TURN_DEG, tangent_m: float = 1.0) -> list[tuple]:
    """(approach lane, connector, angle) of every step the labeler calls a turn, turning > ``min_deg``."""
    out = []
    for c in range(len(g)):
        a = topology.turn_angle(g, c, tangent_m)
        if abs(a) <= min_deg or not g.successors[c]:
            continue
        for p in g.predecessors[c]:
            if topology.turn_class(g, p, c, min_deg, tangent_m) in topology.TURN_CLASSES:
                out.append((p, c, a))
    return out


def straight_connectors(g: LaneGraph, tangent_m: float = 1.0) -> list[tuple[int, int]]:
    """(approach, connector) of straight ways through junctions: a fork's or crossing lane turning
    less than :data:`MAX_STRAIGHT_DEG` (and no turn within the route's next lanes)."""
    crossing = topology.crossing_lanes(g)
    out = []
    for c in range(len(g)):
        if abs(topology.turn_angle(g, c, tangent_m)) >= MAX_STRAIGHT_DEG or not g.successors[c]:
            continue
        for p in g.predecessors[c]:
            if topology.is_fork(g, p) or c in crossing:
                out.append((p, c))
    return out


def polyline(g: LaneGraph, lanes: list[int]) -> np.ndarray:
    pts = np.concatenate([g.centers[lanes[0]], *(g.centers[la][1:] for la in lanes[1:])])
    return resample(pts, STEP_M)


def resample(pts: np.ndarray, step: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    pts, s = pts[keep], s[keep]
    q = np.arange(0.0, s[-1] + 1e-9, step)
    return np.column_stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])])


def arclen(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def normals(pts: np.ndarray) -> np.ndarray:
    d = np.gradient(pts, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
    return np.column_stack([-d[:, 1], d[:, 0]])


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def blend_onto(path: np.ndarray, s: np.ndarray, other: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """``path`` moved onto the polyline ``other`` between arc ``s0`` and ``s1`` (on it after ``s1``)."""
    line = shapely.LineString(other)
    pts = shapely.points(path)
    proj = shapely.line_interpolate_point(line, shapely.line_locate_point(line, pts))
    target = shapely.get_coordinates(proj)
    w = smoothstep((s - s0) / max(s1 - s0, 1e-9))[:, None]
    return (1 - w) * path + w * target


def smooth(path: np.ndarray, k: int) -> np.ndarray:
    if len(path) < 2 * k + 1:
        return path
    w = np.ones(2 * k + 1) / (2 * k + 1)
    pad = np.concatenate([np.repeat(path[:1], k, 0), path, np.repeat(path[-1:], k, 0)])
    return np.column_stack([np.convolve(pad[:, i], w, "valid") for i in (0, 1)])


def route_turns(g: LaneGraph, lanes: list[int], min_deg: float = 30.0) -> list[tuple[float, float]]:
    """(arc of the turn lane's start along the route, angle) of every step the labeler's topology calls
    a turn turning more than ``min_deg`` (the project's definition of a turn)."""
    out, arc = [], float(g.lengths[lanes[0]])
    first = lanes[0]
    if abs(topology.turn_angle(g, first, 1.0)) > min_deg and any(
        topology.turn_class(g, q, first, min_deg, 1.0) in topology.TURN_CLASSES for q in g.predecessors[first]
    ):
        out.append((0.0, topology.turn_angle(g, first, 1.0)))  # a drive starting where a turn lane does
    for a, b in itertools.pairwise(lanes):
        angle = topology.turn_angle(g, b, 1.0)
        if abs(angle) > min_deg and topology.turn_class(g, a, b, min_deg, 1.0) in topology.TURN_CLASSES:
            out.append((arc, angle))
        arc += float(g.lengths[b])
    return out


def isolated(g: LaneGraph, before: list[int], conn: int, after: list[int]) -> bool:
    """Whether no other lane within :data:`ISOLATED_M` of the connector's ends turns."""
    for side in (before[::-1], after):
        walked = 0.0
        for lane in side:
            if walked > ISOLATED_M:
                break
            if lane != conn and abs(topology.turn_angle(g, lane, 1.0)) > topology.JUNCTION_TURN_DEG:
                return False
            walked += float(g.lengths[lane])
    return True


def lane_change_lanes(g: LaneGraph, min_m: float = 40.0) -> list[tuple[int, int, str]]:
    """(lane, neighbour, side) where a lane change of ``min_m`` fits on the lane."""
    out = []
    for i in range(len(g)):
        for side, nb in ((LEFT, g.left[i]), (RIGHT, g.right[i])):
            if nb is not None and g.lengths[i] >= min_m and g.lengths[nb] >= min_m:
                out.append((i, nb, side))
    return out
