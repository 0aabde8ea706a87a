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
The maps, the places drivers turn, go straight or change lanes, and the path geometry are in
:mod:`e2e_scale.labeling.routes` (:func:`urban_intersection` and the connector lists are importable from
here too).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from e2e_scale.labeling import topology
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import TURN
from e2e_scale.labeling.routes import (
    STEP_M,
    arclen,
    blend_onto,
    isolated,
    lane_change_lanes,
    lanes_after,
    lanes_before,
    normals,
    polyline,
    resample,
    route_turns,
    smooth,
    straight_connectors,
    turn_connectors,
    urban_intersection,
)

__all__ = [
    "Drive",
    "drives",
    "lane_change_drive",
    "lane_change_lanes",
    "route_turns",
    "straight_connectors",
    "straight_drive",
    "turn_connectors",
    "turn_drive",
    "urban_intersection",
]

RATE_HZ = 10.0  # state rate of a drive [Hz]
APPROACH_M = 60.0  # driven before the manoeuvre's lane, at most [m]
EXIT_M = 60.0  # driven after it, at most [m]
ENTRY_M = 4.0  # a drive starting this little way into a turn lane still turns there [m]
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


# ------------------------------------------------------------------------------------- the timing


def _timed(
    path: np.ndarray, v_max: np.ndarray, stop_at: float | None, wait_s: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """States at :data:`RATE_HZ` along ``path``: (t, arc) under the speed limit profile ``v_max`` with
    2 m/s^2 acceleration and 2.5 m/s^2 braking, stopping ``wait_s`` at arc ``stop_at``."""
    s = arclen(path)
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
    s = arclen(path)
    n = normals(path)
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
    before = [*lanes_before(g, prev, APPROACH_M - g.lengths[prev]), prev]
    exit_lane = g.successors[conn][0]
    after = [exit_lane, *lanes_after(g, exit_lane, EXIT_M - g.lengths[exit_lane])]
    path = polyline(g, [*before, conn, *after])
    s = arclen(path)
    s0 = float(sum(g.lengths[i] for i in before))
    s1 = s0 + float(g.lengths[conn])
    behaviours = []
    # into the neighbour of the exit lane
    nbs = [nb for nb in (g.left[exit_lane], g.right[exit_lane]) if nb is not None]
    if nbs and g.lengths[exit_lane] > 25 and rng.random() < 0.5:
        nb = nbs[int(rng.integers(len(nbs)))]
        other = polyline(g, [nb, *lanes_after(g, nb, EXIT_M)])
        end = s1 + rng.uniform(5, 15)
        path = blend_onto(path, s, other, s1 - 2.0, end)
        behaviours.append("adjacent_lane")
    # off the centre line at the apex (where the turn stands alone: no driver swings 4 m in a chicane)
    kind = rng.choice(["cut", "wide", "centre"], p=[0.4, 0.4, 0.2])
    if not isolated(g, before, conn, after):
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
            path = path + (inside * amp * bump)[:, None] * normals(path)
            path = smooth(path, 5)
        behaviours.append(f"{kind}_{amp:.1f}m")
    v_cruise, v_turn = rng.uniform(7, 12), rng.uniform(3.5, 6)
    s = arclen(path)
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
    return resample(np.concatenate([path[s < s_t0], arc, path[s > s_t1]]), STEP_M), amp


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


def straight_drive(g: LaneGraph, prev: int, conn: int, rng: np.random.Generator) -> Drive:
    """A drive straight through the junction at ``conn`` (sometimes waiting at the stop line)."""
    before = [*lanes_before(g, prev, APPROACH_M - g.lengths[prev]), prev]
    after = lanes_after(g, conn, EXIT_M)
    path = polyline(g, [*before, conn, *after])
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


def lane_change_drive(g: LaneGraph, lane: int, nb: int, side: str, rng: np.random.Generator) -> Drive:
    """A lane change from ``lane`` onto its neighbour ``nb`` over 25-40 m of the lane."""
    before = lanes_before(g, lane, APPROACH_M * rng.uniform(0.3, 1.0))
    path = polyline(g, [*before, lane])
    onward = lanes_after(g, nb, EXIT_M * rng.uniform(0.3, 1.0))
    turning = [abs(topology.turn_angle(g, la, 1.0)) > topology.JUNCTION_TURN_DEG for la in onward]
    onward = onward[: turning.index(True)] if any(turning) else onward
    other = polyline(g, [nb, *onward])
    s = arclen(path)
    s_lane = float(sum(g.lengths[i] for i in before))
    span = min(rng.uniform(25, 40), 0.8 * g.lengths[lane])
    a = s_lane + rng.uniform(0.05, 0.95) * (g.lengths[lane] - span)
    blended = blend_onto(path, s, other, a, a + span)
    # the rest of the drive on the neighbour's lanes beyond the lane's end
    tail = other[
        shapely.line_locate_point(shapely.LineString(other), shapely.points(blended[-1])) < arclen(other)
    ]
    path = np.concatenate([blended, tail[1:]])
    path = resample(path, STEP_M)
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
