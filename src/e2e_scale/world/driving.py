"""The synthetic driver: routes through the lane graph, lane changes, turns, and a 10 Hz pose history.

Everything after route planning is vectorised over the route's 1 m vertices: the speed profile obeys
speed limits, a lateral-acceleration limit in curves and acceleration limits through running minima
(``v_i² ≤ min_j (v_lim,j² + 2a|s_i − s_j|)``), so no per-step Python loop runs.

Recovery clips (``generate.recovery``, DAgger-style data the paper could not test): short drives that
start perturbed, off the lane centre and heading away from the lane's direction, and steer back to the
centre within a few seconds, so that the model sees how to get back from states its own errors lead to.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from e2e_scale.world.network import District, Network, left_normals

LATERAL_ACCEL_MPS2 = 2.0  # comfortable lateral acceleration in curves
ACCEL_MPS2 = 1.2  # comfortable acceleration
DECEL_MPS2 = 1.8  # comfortable deceleration
MIN_SPEED_MPS = 1.0
LANE_CHANGE_MIN_VERTICES = 40  # lanes shorter than this [m] see no lane change


@dataclass
class Maneuver:
    kind: str  # lane_change_left | lane_change_right | turn_left | turn_right
    start_vertex: int
    end_vertex: int
    from_lane: str
    to_lane: str
    angle_deg: float
    at_fork: bool = True  # a turn out of a lane with several successors (the paper's definition)


@dataclass
class Route:
    points: np.ndarray  # (N, 2) centre-line path, ≤ 1 m apart
    lane_index: np.ndarray  # (N,) index into lane_ids
    lane_ids: list[str]
    maneuvers: list[Maneuver] = field(default_factory=list)


@dataclass
class Drive:
    """A simulated session: ego states at a fixed rate, the lane of each state and what the driver did."""

    timestamp_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    jerk_mps3: np.ndarray
    lane_id: np.ndarray
    maneuvers: list[dict]
    distance_m: float


@dataclass(frozen=True)
class Perturbation:
    """Where a recovery clip starts relative to the lane centre, and how soon it is back on it."""

    offset_m: float  # lateral offset at the start, left positive [m]
    heading_rad: float  # heading error at the start, left positive [rad]
    settle_s: float  # time to get back onto the lane centre (at the starting speed) [s]


def draw_perturbation(
    rng: np.random.Generator, max_offset_m: float, max_heading_deg: float, settle_s: float
) -> Perturbation:
    """A random start: offset of 30-100 % of the maximum either side, heading error up to the maximum."""
    offset = float(rng.uniform(0.3, 1.0) * max_offset_m * rng.choice([-1.0, 1.0]))
    heading = float(np.radians(rng.uniform(-max_heading_deg, max_heading_deg)))
    return Perturbation(offset, heading, float(settle_s))


def recovery_offset(s: np.ndarray, p: Perturbation, settle_m: float) -> np.ndarray:
    """Lateral offset [m] along arc length ``s`` (from 0): a cubic from (offset, slope tan heading) to
    (0, slope 0) at ``settle_m``, zero beyond; its curvature stays small at speed (6 offset / settle²)."""
    t = np.clip(np.asarray(s, dtype=float) / max(settle_m, 1e-6), 0.0, 1.0)
    h00 = 2 * t**3 - 3 * t**2 + 1
    h10 = t**3 - 2 * t**2 + t
    return p.offset_m * h00 + settle_m * np.tan(p.heading_rad) * h10


def plan_recovery_clips(
    plans: list,
    frames_per_clip: int,
    normal_frames: int,
    share: float,
    clip_s: float,
    max_offset_m: float,
    max_heading_deg: float,
    settle_s: float,
    seed: int,
) -> list[tuple[object, Perturbation]]:
    """Recovery clip plans, ``share`` of the world's frames: each a copy of a random session's plan
    (region, district, road type, surface) starting at a random time of it, ``clip_s`` long, perturbed."""
    from dataclasses import replace

    if not plans or share <= 0:
        return []
    rng = np.random.default_rng([seed, 11])
    n = int(np.ceil(share / (1.0 - share) * normal_frames / max(frames_per_clip, 1)))
    out, first = [], max(p.index for p in plans) + 1
    for k in range(n):
        parent = plans[int(rng.integers(len(plans)))]
        at = np.timedelta64(int(rng.uniform(0.0, parent.duration_s)), "s")
        plan = replace(
            parent,
            index=first + k,
            session_id=f"{parent.session_id}-r{k:05d}",
            duration_s=float(clip_s),
            start_time_utc=parent.start_time_utc + at,
        )
        out.append((plan, draw_perturbation(rng, max_offset_m, max_heading_deg, settle_s)))
    return out


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _heading_change_deg(points: np.ndarray) -> float:
    d0 = points[1] - points[0]
    d1 = points[-1] - points[-2]
    delta = np.arctan2(d1[1], d1[0]) - np.arctan2(d0[1], d0[0])
    return float(np.degrees((delta + np.pi) % (2 * np.pi) - np.pi))


def plan_route(
    net: Network,
    district: District,
    min_length_m: float,
    turn_probability: float,
    lane_changes_per_km: float,
    rng: np.random.Generator,
) -> Route:
    """A random route through the district's lane graph, at least ``min_length_m`` long."""
    cur = district.entry_lanes[int(rng.integers(len(district.entry_lanes)))]
    offset = int(rng.integers(0, max(1, len(net.lanes[cur].center) - 2)))
    chunks: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    lane_ids: list[str] = []
    lane_pos: dict[str, int] = {}
    maneuvers: list[Maneuver] = []
    n_points = 0
    length = 0.0

    def label(lane_id: str) -> int:
        if lane_id not in lane_pos:
            lane_pos[lane_id] = len(lane_ids)
            lane_ids.append(lane_id)
        return lane_pos[lane_id]

    while length < min_length_m:
        lane = net.lanes[cur]
        pts = lane.center[offset:]
        lab = np.full(len(pts), label(cur))
        neighbors = [n for n in (lane.left_neighbor, lane.right_neighbor) if n]
        p_change = 1.0 - np.exp(-lane_changes_per_km * lane.length / 1000.0)
        if neighbors and len(pts) > LANE_CHANGE_MIN_VERTICES and rng.random() < p_change:
            target = neighbors[int(rng.integers(len(neighbors)))]
            other = net.lanes[target].center[offset:]
            i0, i1 = int(0.15 * len(pts)), int(0.85 * len(pts))
            w = _smoothstep((np.arange(len(pts)) - i0) / max(1, i1 - i0))[:, None]
            pts = (1 - w) * pts + w * other
            lab = np.where(w[:, 0] < 0.5, label(cur), label(target))
            kind = "lane_change_left" if target == lane.left_neighbor else "lane_change_right"
            skip = 1 if chunks else 0
            maneuvers.append(Maneuver(kind, n_points + i0 - skip, n_points + i1 - skip, cur, target, 0.0))
            cur = target
        offset = 0
        if chunks:  # a successor starts where its predecessor ends: drop the shared vertex
            pts, lab = pts[1:], lab[1:]
        chunks.append(pts)
        labels.append(lab)
        if len(pts) > 1:
            length += float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        n_points += len(pts)
        successors = net.lanes[cur].next
        if not successors:
            break
        turns = [s for s in successors if net.lanes[s].turn]
        straight = [s for s in successors if not net.lanes[s].turn]
        at_fork = len(successors) > 1
        if turns and (not straight or rng.random() < turn_probability):
            nxt = turns[int(rng.integers(len(turns)))]
            conn = net.lanes[nxt]
            maneuvers.append(
                Maneuver(
                    f"turn_{conn.turn}",
                    n_points - 1,
                    n_points - 1 + len(conn.center) - 1,
                    cur,
                    conn.next[0],
                    _heading_change_deg(conn.center),
                    at_fork,
                )
            )
        else:
            nxt = straight[int(rng.integers(len(straight)))]
        cur = nxt
    return Route(np.concatenate(chunks), np.concatenate(labels), lane_ids, maneuvers)


def smooth_noise(rng: np.random.Generator, n: int, correlation: float) -> np.ndarray:
    """Unit-variance noise, Gaussian-correlated over ``correlation`` samples.

    Scaled by the filter's theoretical gain, not the sample's std, so short routes get no wild amplitudes.
    """
    gain = (2.0 * correlation * np.sqrt(np.pi)) ** -0.5
    return gaussian_filter1d(rng.normal(size=n), correlation, mode="reflect") / gain


def speed_profile(s: np.ndarray, limit_mps: np.ndarray, curvature: np.ndarray) -> np.ndarray:
    """Speed along arc length under speed limits, a curve limit and acceleration limits [m/s]."""
    v_curve = np.sqrt(LATERAL_ACCEL_MPS2 / np.maximum(np.abs(curvature), 1e-6))
    v2 = np.minimum(limit_mps, v_curve) ** 2
    # forward pass: v_i² ≤ min_{j≤i} (v_j² + 2 a (s_i − s_j)); backward pass with the deceleration
    v2 = np.minimum(v2, 2 * ACCEL_MPS2 * s + np.minimum.accumulate(v2 - 2 * ACCEL_MPS2 * s))
    rev = np.minimum.accumulate((v2 + 2 * DECEL_MPS2 * s)[::-1])[::-1]
    v2 = np.minimum(v2, rev - 2 * DECEL_MPS2 * s)
    return np.maximum(np.sqrt(np.maximum(v2, 0.0)), MIN_SPEED_MPS)


def simulate_drive(
    net: Network,
    route: Route,
    duration_s: float,
    rate_hz: float,
    lateral_noise_m: float,
    speed_noise: float,
    rng: np.random.Generator,
    perturbation: Perturbation | None = None,
) -> Drive:
    """Drive ``route`` for ``duration_s`` (or to its end): states at ``rate_hz`` with noise on the path.

    With a ``perturbation`` the drive starts off the lane centre and steers back to it (a recovery clip).
    """
    pts = route.points
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    tangent_heading = np.unwrap(np.arctan2(*np.gradient(pts, axis=0).T[::-1]))
    curvature = gaussian_filter1d(np.gradient(tangent_heading) / np.maximum(np.gradient(s), 1e-6), 3.0)
    # a smooth lateral offset: the irreducible part of the driver the model cannot see
    lateral = smooth_noise(rng, len(pts), 40.0) * lateral_noise_m
    limits = np.array([net.lanes[lid].speed_limit_mps for lid in route.lane_ids])[route.lane_index]
    variation = smooth_noise(rng, len(pts), 300.0) * speed_noise
    limits = limits * rng.uniform(0.9, 1.03) * (1.0 + variation)
    v = gaussian_filter1d(speed_profile(s, limits, curvature), 8.0)
    if perturbation is not None:
        lateral = lateral + recovery_offset(s, perturbation, perturbation.settle_s * max(float(v[0]), 3.0))
    noisy = pts + left_normals(pts) * lateral[:, None]
    t_of_s = np.concatenate([[0.0], np.cumsum(seg / (0.5 * (v[1:] + v[:-1])))])
    dt = 1.0 / rate_hz
    t = np.arange(0.0, min(duration_s, t_of_s[-1]), dt)
    s_t = np.interp(t, t_of_s, s)
    x = np.interp(s_t, s, noisy[:, 0])
    y = np.interp(s_t, s, noisy[:, 1])
    noisy_heading = np.unwrap(np.arctan2(*np.gradient(noisy, axis=0).T[::-1]))
    heading = np.interp(s_t, s, noisy_heading)
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    speed = np.interp(s_t, s, v)
    accel = np.gradient(speed, dt) if len(t) > 1 else np.zeros_like(t)
    jerk = np.gradient(accel, dt) if len(t) > 1 else np.zeros_like(t)
    vertex = np.clip(np.searchsorted(s, s_t), 0, len(s) - 1)
    lane_id = np.asarray(route.lane_ids, dtype=object)[route.lane_index[vertex]]
    maneuvers = []
    for m in route.maneuvers:
        start, end = np.searchsorted(s_t, [s[m.start_vertex], s[min(m.end_vertex, len(s) - 1)]])
        if start >= len(t) - 1 or end <= start:
            continue
        maneuvers.append(
            {
                "kind": m.kind,
                "start_state": int(start),
                "end_state": int(min(end, len(t) - 1)),
                "from_lane": m.from_lane,
                "to_lane": m.to_lane,
                "angle_deg": m.angle_deg,
                "at_fork": m.at_fork,
            }
        )
    return Drive(t, x, y, heading, speed, accel, jerk, lane_id, maneuvers, float(s_t[-1] - s_t[0]))


def route_length_for(duration_s: float, net: Network, district: District) -> float:
    """Route length that a session of ``duration_s`` cannot outrun [m]."""
    fastest = max(net.lanes[lid].speed_limit_mps for lid in district.lane_ids[:50])
    return duration_s * fastest * 1.15 + 200.0
