"""Driver models on real lane maps, with ground truth: what real drivers do at intersections.

Pure functions of a :class:`~e2e_scale.labeling.graph.LaneGraph` and a random generator, shared by the
tests (``tests/test_labeling_drivers.py``) and ``benchmarks/label_real.py``. Each :class:`Drive` is one
session: 10 Hz states (time, position, heading) and its ground-truth actions at the states where they
happen. Behaviours, each drawn at random per drive:

- **corner cutting / wide turns**: the path leaves the connector's centre line by 3-4 m at its apex:
  inside (no more than 60 % of the connector's radius), blended in over the approach and out over the
  exit; or outside, on a circle tangent to the approach and exit lines (reaching at most 10 m further
  along them, so a shallow turn swings out less);
- **turning into the adjacent lane**: after the connector the driver ends in the exit lane's
  same-direction neighbour, blended over 5-15 m (one action: the turn, at the connector's angle);
- **waiting at the stop line**: 2-4 s at speed 0 up to 3 m before the connector;
- **short tracks**: 4-8 s around the connector's start;
- **straight drives through junctions** (no action) and **lane changes** near and inside them.

Every drive has a smooth lateral wander (0.25 m, ~30 m correlation) and white position noise (5 cm).
:func:`urban_intersection` builds a four-arm junction of two lanes each way (the layout of the CommonRoad,
AV2 and nuScenes intersections: turn connectors overlapping in the junction box, neighbours on the arms).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import shapely

from e2e_scale.labeling import topology
from e2e_scale.labeling.graph import LaneGraph, build_lane_graph
from e2e_scale.labeling.params import LEFT, RIGHT, TURN

RATE_HZ = 10.0  # state rate of a drive [Hz]
STEP_M = 0.5  # spacing of a drive's path before timing [m]
APPROACH_M = 60.0  # driven before the manoeuvre's lane, at most [m]
EXIT_M = 60.0  # driven after it, at most [m]
MIN_TURN_DEG = 35.0  # connectors turning more than this are the turns drivers take [deg]
MAX_STRAIGHT_DEG = 10.0  # connectors turning less than this are the straight ways through [deg]
LANE_W = 3.5  # lane width of the urban intersection [m]
ENTRY_M = 4.0  # a drive starting this little way into a turn lane still turns there [m]
ISOLATED_M = 15.0  # drivers cut or swing wide only where no other lane this close to a turn turns [m]
WIDE_REACH_M = 10.0  # a wide turn drives on at most this far along the approach and exit lines [m]


@dataclass
class Drive:
    """One session with its ground truth."""

    kind: str  # turn, straight, lane_change
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    events: list[dict] = field(default_factory=list)  # action, state (where it happens), angle_deg
    behaviours: tuple[str, ...] = ()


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


def _back(g: LaneGraph, lane: int, metres: float, rng: np.random.Generator) -> list[int]:
    """Lanes driven before ``lane`` over ``metres`` (the straightest way in)."""
    out, walked = [], 0.0
    while walked < metres and g.predecessors[lane]:
        lane = _straightest(g, g.predecessors[lane])
        if lane in out:
            break
        out.insert(0, lane)
        walked += g.lengths[lane]
    return out


def _forward(g: LaneGraph, lane: int, metres: float, rng: np.random.Generator) -> list[int]:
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


def _polyline(g: LaneGraph, lanes: list[int]) -> np.ndarray:
    pts = np.concatenate([g.centers[lanes[0]], *(g.centers[la][1:] for la in lanes[1:])])
    return _resample(pts, STEP_M)


def _resample(pts: np.ndarray, step: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    pts, s = pts[keep], s[keep]
    q = np.arange(0.0, s[-1] + 1e-9, step)
    return np.column_stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])])


def _arclen(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def _normals(pts: np.ndarray) -> np.ndarray:
    d = np.gradient(pts, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
    return np.column_stack([-d[:, 1], d[:, 0]])


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _blend_onto(path: np.ndarray, s: np.ndarray, other: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """``path`` moved onto the polyline ``other`` between arc ``s0`` and ``s1`` (on it after ``s1``)."""
    line = shapely.LineString(other)
    pts = shapely.points(path)
    proj = shapely.line_interpolate_point(line, shapely.line_locate_point(line, pts))
    target = shapely.get_coordinates(proj)
    w = _smoothstep((s - s0) / max(s1 - s0, 1e-9))[:, None]
    return (1 - w) * path + w * target


# ------------------------------------------------------------------------------------- the timing


def _timed(
    path: np.ndarray, v_max: np.ndarray, stop_at: float | None, wait_s: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """States at :data:`RATE_HZ` along ``path``: (t, arc) under the speed limit profile ``v_max`` with
    2 m/s^2 acceleration and 2.5 m/s^2 braking, stopping ``wait_s`` at arc ``stop_at``."""
    s = _arclen(path)
    v = v_max.copy()
    if stop_at is not None:
        k = int(np.searchsorted(s, stop_at))
        v[k] = 0.0
    for i in range(1, len(s)):  # acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * 2.0 * (s[i] - s[i - 1])))
    for i in range(len(s) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * 2.5 * (s[i + 1] - s[i])))
    v = np.maximum(v, 0.0)
    ds = np.diff(s)
    dt = 2 * ds / np.maximum(v[1:] + v[:-1], 0.05)
    tt = np.concatenate([[0.0], np.cumsum(dt)])
    if stop_at is not None:
        tt[k:] += wait_s  # standing still at the stop line
        tt = np.insert(tt, k, tt[k] - wait_s)
        s = np.insert(s, k, s[k])
    t = np.arange(0.0, tt[-1], 1.0 / RATE_HZ)
    return t, np.interp(t, tt, s)


def _states(
    path: np.ndarray, t: np.ndarray, arc: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, ...]:
    """(t, x, y, heading) of the states at ``arc`` along ``path``, with wander and noise."""
    s = _arclen(path)
    n = _normals(path)
    k = max(int(30.0 / STEP_M), 1)
    wander = np.convolve(rng.normal(0, 1, len(s) + 2 * k), np.hanning(2 * k + 1), "same")[k:-k]
    wander *= 0.25 / max(wander.std(), 1e-9)
    moved = path + wander[:, None] * n
    x = np.interp(arc, s, moved[:, 0]) + rng.normal(0, 0.05, len(arc))
    y = np.interp(arc, s, moved[:, 1]) + rng.normal(0, 0.05, len(arc))
    tan = np.gradient(moved, axis=0)
    hs = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
    h = np.interp(arc, s, hs) + rng.normal(0, np.radians(1.0), len(arc))
    return t, x, y, h


def _state_at(arc: np.ndarray, where: float) -> int:
    return int(min(np.searchsorted(arc, where), len(arc) - 1))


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


def _events(turns: list[tuple[float, float]], t: np.ndarray, arc: np.ndarray) -> list[dict]:
    """The turns a (cropped) drive passes, or starts at most :data:`ENTRY_M` into."""
    return [
        {"action": TURN, "state": _state_at(arc, a), "angle_deg": float(angle)}
        for a, angle in turns
        if arc[0] - ENTRY_M <= a <= arc[-1]
    ]


# ------------------------------------------------------------------------------------- the drives


def turn_drive(g: LaneGraph, prev: int, conn: int, angle: float, rng: np.random.Generator) -> Drive:
    """A drive through the turn ``prev`` -> ``conn`` with behaviours drawn at random."""
    before = [*_back(g, prev, APPROACH_M - g.lengths[prev], rng), prev]
    exit_lane = g.successors[conn][0]
    after = [exit_lane, *_forward(g, exit_lane, EXIT_M - g.lengths[exit_lane], rng)]
    path = _polyline(g, [*before, conn, *after])
    s = _arclen(path)
    s0 = float(sum(g.lengths[i] for i in before))
    s1 = s0 + float(g.lengths[conn])
    behaviours = []
    # into the neighbour of the exit lane
    nbs = [nb for nb in (g.left[exit_lane], g.right[exit_lane]) if nb is not None]
    if nbs and g.lengths[exit_lane] > 25 and rng.random() < 0.5:
        nb = nbs[int(rng.integers(len(nbs)))]
        other = _polyline(g, [nb, *_forward(g, nb, EXIT_M, rng)])
        end = s1 + rng.uniform(5, 15)
        path = _blend_onto(path, s, other, s1 - 2.0, end)
        behaviours.append("adjacent_lane")
    # off the centre line at the apex (where the turn stands alone: no driver swings 4 m in a chicane)
    kind = rng.choice(["cut", "wide", "centre"], p=[0.4, 0.4, 0.2])
    if not _isolated(g, before, conn, after):
        kind = "centre"
    if kind != "centre":
        radius = (s1 - s0) / max(np.radians(abs(angle)), 1e-6)
        amp = rng.uniform(3.0, 4.0)
        inside = np.sign(angle) * (1 if kind == "cut" else -1)
        if kind == "cut":
            amp = min(amp, 0.6 * radius)
        wide = _wide_turn(path, s, s0, s1, amp) if kind == "wide" else None
        if wide is not None:
            path, amp = wide
        else:
            apex, half = 0.5 * (s0 + s1), 0.5 * (s1 - s0) + 3.0
            bump = np.cos(np.clip((s - apex) / half, -1, 1) * np.pi / 2) ** 2
            path = path + (inside * amp * bump)[:, None] * _normals(path)
            path = _smooth(path, 5)
        behaviours.append(f"{kind}_{amp:.1f}m")
    v_cruise, v_turn = rng.uniform(7, 12), rng.uniform(3.5, 6)
    s = _arclen(path)
    v = np.full(len(s), v_cruise)
    v[(s > s0 - 3) & (s < s1 + 3)] = v_turn
    stop = None
    wait = 0.0
    if rng.random() < 0.5:
        stop, wait = s0 - rng.uniform(0.5, 3.0), rng.uniform(2.0, 4.0)
        behaviours.append(f"wait_{wait:.1f}s")
    t, arc = _timed(path, v, stop, wait, rng)
    event_arc = s0
    if rng.random() < 0.3:
        t, arc = _short(t, arc, event_arc, rng)
        behaviours.append(f"short_{t[-1] - t[0]:.1f}s_{arc[-1] - arc[0]:.0f}m")
    t, x, y, h = _states(path, t, arc, rng)
    events = _events(route_turns(g, [*before, conn, *after]), t, arc)
    return Drive("turn", t - t[0], x, y, h, events, tuple(behaviours))


def _wide_turn(path: np.ndarray, s: np.ndarray, s0: float, s1: float, amp: float) -> tuple | None:
    """A wide turn: the connector (arc ``s0`` to ``s1`` of ``path``) replaced by a circle tangent to the
    approach and exit lines whose apex lies ``amp`` outside the connector's (the ego drives on into the
    junction before it turns, never swinging out), at most :data:`WIDE_REACH_M` on along each line;
    (path, the apex offset), or None where the geometry does not allow it."""
    k0, k1 = (int(np.searchsorted(s, v)) for v in (s0, s1))
    if k0 < 4 or k1 + 4 >= len(path):
        return None
    u0, u1 = path[k0] - path[k0 - 4], path[k1 + 4] - path[k1]
    u0, u1 = u0 / np.linalg.norm(u0), u1 / np.linalg.norm(u1)
    theta = float(np.arctan2(u0[0] * u1[1] - u0[1] * u1[0], u0 @ u1))
    if abs(theta) < np.radians(30) or abs(theta) > np.radians(150):
        return None
    a, b = np.linalg.solve(np.column_stack([u0, u1]), path[k1] - path[k0])
    if a <= 0 or b <= 0:
        return None
    corner = path[k0] + a * u0
    k = 1.0 / np.cos(abs(theta) / 2) - 1.0
    amp = min(amp, WIDE_REACH_M * k / np.tan(abs(theta) / 2))  # a shallow turn swings out less
    radius = float(np.min(np.linalg.norm(path[k0 : k1 + 1] - corner, axis=1))) / k + amp / k
    reach = radius * np.tan(abs(theta) / 2)
    t0, t1 = corner - reach * u0, corner + reach * u1
    s_t0, s_t1 = s0 + a - reach, s1 + reach - b
    if s_t0 < 1.0 or s_t1 > s[-1] - 1.0:
        return None
    normal = np.sign(theta) * np.array([-u0[1], u0[0]])
    centre = t0 + radius * normal
    start = np.arctan2(*(t0 - centre)[::-1])
    sweep = np.linspace(0.0, theta, max(int(abs(theta) * radius / STEP_M), 8))
    arc = centre + radius * np.column_stack([np.cos(start + sweep), np.sin(start + sweep)])
    del t1
    return _resample(np.concatenate([path[s < s_t0], arc, path[s > s_t1]]), STEP_M), amp


def _isolated(g: LaneGraph, before: list[int], conn: int, after: list[int]) -> bool:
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


def _short(t: np.ndarray, arc: np.ndarray, event_arc: float, rng: np.random.Generator) -> tuple:
    """A 4-8 s piece of a drive that reaches ``event_arc`` between 1 s in and 2 s before its end, made
    longer where it would drive less than 15 m (a wait in it) and shorter where more than 40 m."""
    dur = rng.uniform(4.0, 8.0)
    te = float(np.interp(event_arc, arc, t))
    t0 = float(np.clip(te - rng.uniform(1.0, dur - 2.0), 0.0, max(t[-1] - dur, 0.0)))
    t1 = t0 + dur
    a0 = float(np.interp(t0, t, arc))
    t1 = max(t1, float(np.interp(a0 + 15.0, arc, t)))
    t1 = max(min(t1, float(np.interp(a0 + 40.0, arc, t))), te + 2.0, t0 + 4.0)
    keep = (t >= t0) & (t <= t1)
    return t[keep], arc[keep]


def _smooth(path: np.ndarray, k: int) -> np.ndarray:
    if len(path) < 2 * k + 1:
        return path
    w = np.ones(2 * k + 1) / (2 * k + 1)
    pad = np.concatenate([np.repeat(path[:1], k, 0), path, np.repeat(path[-1:], k, 0)])
    return np.column_stack([np.convolve(pad[:, i], w, "valid") for i in (0, 1)])


def straight_drive(g: LaneGraph, prev: int, conn: int, rng: np.random.Generator) -> Drive:
    """A drive straight through the junction at ``conn`` (sometimes waiting at the stop line)."""
    before = [*_back(g, prev, APPROACH_M - g.lengths[prev], rng), prev]
    after = _forward(g, conn, EXIT_M, rng)
    path = _polyline(g, [*before, conn, *after])
    s0 = float(sum(g.lengths[i] for i in before))
    behaviours = []
    v = np.full(len(path), rng.uniform(7, 13))
    stop, wait = None, 0.0
    if rng.random() < 0.4:
        stop, wait = s0 - rng.uniform(0.5, 3.0), rng.uniform(2.0, 4.0)
        behaviours.append(f"wait_{wait:.1f}s")
    t, arc = _timed(path, v, stop, wait, rng)
    if rng.random() < 0.3:
        t, arc = _short(t, arc, s0, rng)
        behaviours.append(f"short_{t[-1] - t[0]:.1f}s")
    t, x, y, h = _states(path, t, arc, rng)
    events = _events(route_turns(g, [*before, conn, *after]), t, arc)
    return Drive("turn" if events else "straight", t - t[0], x, y, h, events, tuple(behaviours))


def lane_change_lanes(g: LaneGraph, min_m: float = 40.0) -> list[tuple[int, int, str]]:
    """(lane, neighbour, side) where a lane change of ``min_m`` fits on the lane."""
    out = []
    for i in range(len(g)):
        for side, nb in ((LEFT, g.left[i]), (RIGHT, g.right[i])):
            if nb is not None and g.lengths[i] >= min_m and g.lengths[nb] >= min_m:
                out.append((i, nb, side))
    return out


def lane_change_drive(g: LaneGraph, lane: int, nb: int, side: str, rng: np.random.Generator) -> Drive:
    """A lane change from ``lane`` onto its neighbour ``nb`` over 25-40 m of the lane."""
    before = _back(g, lane, APPROACH_M * rng.uniform(0.3, 1.0), rng)
    path = _polyline(g, [*before, lane])
    onward = _forward(g, nb, EXIT_M * rng.uniform(0.3, 1.0), rng)
    turning = [abs(topology.turn_angle(g, la, 1.0)) > topology.JUNCTION_TURN_DEG for la in onward]
    onward = onward[: turning.index(True)] if any(turning) else onward
    other = _polyline(g, [nb, *onward])
    s = _arclen(path)
    s_lane = float(sum(g.lengths[i] for i in before))
    span = min(rng.uniform(25, 40), 0.8 * g.lengths[lane])
    a = s_lane + rng.uniform(0.05, 0.95) * (g.lengths[lane] - span)
    blended = _blend_onto(path, s, other, a, a + span)
    # the rest of the drive on the neighbour's lanes beyond the lane's end
    tail = other[
        shapely.line_locate_point(shapely.LineString(other), shapely.points(blended[-1])) < _arclen(other)
    ]
    path = np.concatenate([blended, tail[1:]])
    path = _resample(path, STEP_M)
    v = np.full(len(path), rng.uniform(7, 13))
    t, arc = _timed(path, v, None, 0.0, rng)
    t, x, y, h = _states(path, t, arc, rng)
    events = [{"action": side, "state": _state_at(arc, a + 0.5 * span), "angle_deg": 0.0}]
    events += _events(route_turns(g, [*before, lane]), t, arc)
    return Drive("lane_change", t - t[0], x, y, h, events, ())


def drives(
    g: LaneGraph, n: int, seed: int = 0, mix: tuple[float, float, float] = (0.45, 0.35, 0.2)
) -> list[Drive]:
    """``n`` drives on ``g``: turns, straight drives through junctions and lane changes (shares ``mix``,
    of the kinds the map has)."""
    rng = np.random.default_rng(seed)
    turns, straights, changes = turn_connectors(g), straight_connectors(g), lane_change_lanes(g)
    kinds = [
        k
        for k, have in zip(("turn", "straight", "lane_change"), (turns, straights, changes), strict=True)
        if have
    ]
    share = np.array([m for m, have in zip(mix, (turns, straights, changes), strict=True) if have])
    out = []
    for _ in range(n):
        kind = kinds[int(rng.choice(len(kinds), p=share / share.sum()))]
        if kind == "turn":
            prev, conn, angle = turns[int(rng.integers(len(turns)))]
            out.append(turn_drive(g, prev, conn, angle, rng))
        elif kind == "straight":
            prev, conn = straights[int(rng.integers(len(straights)))]
            out.append(straight_drive(g, prev, conn, rng))
        else:
            lane, nb, side = changes[int(rng.integers(len(changes)))]
            out.append(lane_change_drive(g, lane, nb, side, rng))
    return out
