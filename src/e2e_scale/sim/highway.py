"""``closed_loop/sim=highway_env``: the open-source highway-env drives the egos, the traffic and the roads.

highway-env (``pip install -e '.[sim]'``) provides the road network (its lanes: straight, circular arcs,
sines), the traffic (IDM for speed, MOBIL for lane changes) and the ego's dynamics (its own kinematic
bicycle, referenced at the vehicle centre). What stays ours, so both backends measure the same thing:
- an adapter turns its ``RoadNetwork`` into our lane ``Network`` and so a trajdata ``VectorMap``: the
  project's renderer draws the cameras from it and the drivable area (the union of all lane polygons)
  comes from it;
- the controller (pure pursuit + PID on the model's trajectory) and the vehicle's limits: its steering
  command is converted to the steering angle that gives highway-env's bicycle the same path curvature;
- the failure: a footprint corner outside the drivable area (highway-env's ``on_road`` only tests the
  vehicle centre against its current lane), and MDBF.
Contacts with traffic are counted apart (``collisions``), not as failures: the ego cannot see the traffic
(the renderer draws no vehicles) and is not collidable, so traffic is never stopped dead by it.

Road networks (highway-env's own highway is straight): ``circuit``, a closed multi-lane stadium of two
straights and two half circles; ``winding``, an open highway of straights and arcs turning left and
right, drawn from the map seed; ``straight``, highway-env's ``straight_road_network``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.sim.vehicle import VehicleParams
from e2e_scale.world.network import MAX_VERTEX_SPACING_M, District, Lane, Network

if TYPE_CHECKING:  # the road and scenario modules (shapely, scipy) load when a run builds its roads
    from omegaconf import DictConfig

    from e2e_scale.sim.loop import DynamicsFactory
    from e2e_scale.sim.road import Route
    from e2e_scale.sim.scenarios import Instance, Scenario

HIGHWAY_ENV_SCENARIOS = ("circuit", "winding", "straight")
INSTALL_HINT = "pip install -e '.[sim]' (the highway-env, gymnasium and pygame packages)"
_SPACING_M = 0.9 * MAX_VERTEX_SPACING_M  # centre-line vertices of the adapted lanes [m]
_SPAWN_GAP_M = 30.0  # traffic spawns at least this far from the ego and from each other [m]
_CONTACT_M = 8.0  # traffic within this distance of the ego is tested for contact [m]


def require_highway_env():
    """The highway_env module, or a one-line UserError naming the extra to install."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless; the env's own render is not used
    try:
        import highway_env
    except ImportError as err:
        raise UserError(
            f"closed_loop/sim=highway_env: the highway-env package is not installed ({err.name}); "
            f"{INSTALL_HINT}"
        ) from None
    return highway_env


# -- road networks ---------------------------------------------------------------------------------------


def _left(theta: float) -> np.ndarray:
    return np.array([-np.sin(theta), np.cos(theta)])


def _arc(p: np.ndarray, theta: float, radius: float, angle: float, k: int, s: HighwayEnvSettings, v):
    """Lane ``k`` (counted rightwards from the reference lane at ``p``) of an arc turning by ``angle``."""
    from highway_env.road import lane as lane_mod

    left = angle > 0
    centre = p + (radius if left else -radius) * _left(theta)
    start = theta - np.pi / 2 if left else theta + np.pi / 2
    r_k = radius + k * s.lane_width_m if left else radius - k * s.lane_width_m
    return lane_mod.CircularLane(
        centre,
        r_k,
        start,
        start + angle,
        clockwise=left,  # highway-env's "clockwise" is counter-clockwise in a y-up frame
        width=s.lane_width_m,
        speed_limit=v,
    )


def _add_pieces(net, pieces: list[tuple[str, float, float]], s: HighwayEnvSettings, closed: bool):
    """Chain straights (``("s", length, 0)``) and arcs (``("a", radius, angle)``) into road segments."""
    from highway_env.road import lane as lane_mod

    v = s.speed_mps * s.traffic_speed_max * 1.05  # IDM clips its target speed to the limit
    p, theta = np.zeros(2), 0.0
    n = len(pieces)
    for j, (kind, a, b) in enumerate(pieces):
        frm, to = str(j), str((j + 1) % n if closed else j + 1)
        for k in range(s.lanes):
            off = -k * s.lane_width_m * _left(theta)
            if kind == "s":
                d = np.array([np.cos(theta), np.sin(theta)])
                lane = lane_mod.StraightLane(p + off, p + off + a * d, width=s.lane_width_m, speed_limit=v)
            else:
                lane = _arc(p, theta, a, b, k, s, v)
            net.add_lane(frm, to, lane)
        ref = net.get_lane((frm, to, 0))
        p, theta = ref.position(ref.length, 0.0), float(ref.heading_at(ref.length))
    return net


def road_network(name: str, s: HighwayEnvSettings, length_m: float, seed: int):
    """A highway-env RoadNetwork: the closed ``circuit``, the ``winding`` road or the ``straight`` one."""
    require_highway_env()
    from highway_env.road.road import RoadNetwork

    net = RoadNetwork()
    if name == "straight":
        return net.straight_road_network(
            s.lanes, length=length_m, speed_limit=s.speed_mps * s.traffic_speed_max * 1.05
        )
    if name == "circuit":
        r = s.curve_radius_m
        pieces = [("s", s.straight_m, 0.0), ("a", r, np.pi), ("s", s.straight_m, 0.0), ("a", r, np.pi)]
        return _add_pieces(net, pieces, s, closed=True)
    if name == "winding":
        rng = np.random.default_rng([seed, 7])
        pieces, total, sign = [], 0.0, 1.0
        min_radius = s.curve_radius_m * 0.7
        while total < length_m:
            straight = float(rng.uniform(0.25, 1.0) * s.straight_m)
            radius = float(max(min_radius, rng.uniform(0.7, 1.3) * s.curve_radius_m))
            angle = float(np.radians(rng.uniform(25.0, 70.0)))
            pieces += [("s", straight, 0.0), ("a", radius, sign * angle)]
            total += straight + radius * angle
            sign = -sign if rng.random() < 0.8 else sign
        pieces.append(("s", 200.0, 0.0))
        return _add_pieces(net, pieces, s, closed=False)
    choices = ", ".join(HIGHWAY_ENV_SCENARIOS)
    raise UserError(f"closed_loop.highway_env.scenarios: unknown scenario {name!r}; choose {choices}")


# -- the adapter: highway-env lanes -> our Network -> trajdata VectorMap ------------------------------------


def lane_name(index: tuple[str, str, int]) -> str:
    return f"he:{index[0]}>{index[1]}#{index[2]}"


def to_network(road_net, road_type: str = "motorway", district: str = "highway_env") -> Network:
    """Our lane Network of a highway-env RoadNetwork: sampled centre lines and edges, successors, neighbours.

    Lanes of one road segment share their sampling (vertex i of each lies on the same cross-section); a
    lane's successor is the lane of the same index on each next segment (highway-env's own rule);
    neighbours are the lanes of the segment one lane width to the left or right.
    """
    net = Network()
    index_of: dict[str, tuple[str, str, int]] = {}
    for frm, tos in road_net.graph.items():
        for to, lanes in tos.items():
            n = max(2, int(np.ceil(max(ln.length for ln in lanes) / _SPACING_M)) + 1)
            frac = np.linspace(0.0, 1.0, n)
            for k, ln in enumerate(lanes):
                s = frac * ln.length
                w = [ln.width_at(x) / 2 for x in s]
                centre = np.array([ln.position(x, 0.0) for x in s])
                left = np.array([ln.position(x, h) for x, h in zip(s, w, strict=True)])
                right = np.array([ln.position(x, -h) for x, h in zip(s, w, strict=True)])
                lid = lane_name((frm, to, k))
                index_of[lid] = (frm, to, k)
                limit = float(ln.speed_limit) if ln.speed_limit else 30.0
                net.add(Lane(lid, centre, left, right, road_type, limit, district))
            mid = [ln.length / 2 for ln in lanes]
            for k, ln in enumerate(lanes):
                for j, other in enumerate(lanes):
                    if j == k:
                        continue
                    _lon, lat = ln.local_coordinates(other.position(mid[j], 0.0))
                    if abs(abs(lat) - ln.width_at(mid[k])) < 0.25 * ln.width_at(mid[k]):
                        side = "left_neighbor" if lat > 0 else "right_neighbor"
                        setattr(net.lanes[lane_name((frm, to, k))], side, lane_name((frm, to, j)))
    for lid, (_frm, to, k) in index_of.items():
        for nxt, lanes in road_net.graph.get(to, {}).items():
            net.connect(lid, lane_name((to, nxt, min(k, len(lanes) - 1))))
    net.districts[district] = District(district, road_type, list(net.lanes), list(net.lanes))
    return net


# -- scenarios ---------------------------------------------------------------------------------------------


def highway_env_scenario(
    name: str,
    s: HighwayEnvSettings,
    length_km: float,
    map_seed: int,
    instances: int,
    daylight: str = "day",
    surface: str = "dry",
) -> Scenario:
    """A highway-env road network as a Scenario (map, drivable area, renderer scene on first use)."""
    from e2e_scale.sim.scenarios import ROUTE_MARGIN_M, Scenario

    length_m = float(length_km) * 1000.0
    spread = 60.0 * np.ceil(instances / max(s.lanes, 1))  # instances on an open road start apart
    road_net = road_network(name, s, length_m + ROUTE_MARGIN_M + spread + 100.0, map_seed)
    return Scenario.on_network(
        name,
        to_network(road_net),
        f"closed_loop:highway_env_{name}",
        speed_mps=float(s.speed_mps),
        length_m=length_m,
        daylight=daylight,
        surface=surface,
        seed=map_seed,
        sim=road_net,
    )


def highway_env_instances(
    scenario: Scenario, index: int, count: int, s: HighwayEnvSettings
) -> list[Instance]:
    """``count`` drives spread over the lanes, and around the circuit or along the start of an open road."""
    from e2e_scale.sim.road import lane_chain, route_from_lanes
    from e2e_scale.sim.scenarios import LATERAL_MPS2, ROUTE_MARGIN_M, Instance

    road_net = scenario.sim
    groups = [(frm, to) for frm, tos in road_net.graph.items() for to in tos]
    closed = all(to in road_net.graph for _frm, to in groups)
    out = []
    for i in range(count):
        lane_k = i % s.lanes
        if closed:
            frm, to = groups[(i * len(groups)) // max(count, 1)]
            start_s = 0.0
        else:
            frm, to = groups[0]
            start_s = 60.0 * (i // s.lanes) + 20.0
        start = lane_name((frm, to, min(lane_k, len(road_net.graph[frm][to]) - 1)))
        chain = lane_chain(scenario.network.lanes, start, start_s + scenario.length_m + ROUTE_MARGIN_M)
        route = route_from_lanes(scenario.network.lanes, chain)
        route.limit_speed(scenario.speed_mps, LATERAL_MPS2, 2.0)
        out.append(Instance(index, route, start_s))
    return out


# -- dynamics ----------------------------------------------------------------------------------------------


@cache
def _ego_class():
    """A highway-env Vehicle whose length, width and top speed are the instance's, not the class's."""
    from highway_env.vehicle.kinematics import Vehicle

    class Ego(Vehicle):
        def __init__(self, road, position, heading, speed, length, width, max_speed) -> None:
            self.LENGTH, self.WIDTH, self.MAX_SPEED, self.MIN_SPEED = length, width, max_speed, 0.0
            super().__init__(road, position, heading, speed)

    return Ego


@dataclass
class Collision:
    instance: int
    step: int
    x: float
    y: float
    other_speed_mps: float
    speed_mps: float


class HighwayEnvDynamics:
    """One highway-env ``Road`` per instance: the ego (a highway-env Vehicle) and IDM/MOBIL traffic.

    The controller's steering angle for our wheelbase gives a path curvature; the ego gets the steering
    angle that gives highway-env's bicycle (reference at the centre, axles at +-length/2) that curvature.
    The vehicle's limits (steering angle and rate, acceleration, braking, no reversing) apply as for ours.
    """

    def __init__(
        self,
        scenarios: list[Scenario],
        insts: list[Instance],
        poses: np.ndarray,
        speeds: np.ndarray,
        vehicle: VehicleParams,
        settings: HighwayEnvSettings,
        seed: int = 0,
    ) -> None:
        require_highway_env()
        from highway_env.road.road import Road
        from highway_env.vehicle.behavior import IDMVehicle

        self.p, self.s = vehicle, settings
        self.back = vehicle.length_m / 2 - vehicle.rear_overhang_m  # rear axle -> centre [m]
        self.roads, self.egos = [], []
        self.steer = np.zeros(len(insts))
        self.collisions: list[Collision] = []
        self._contact: list[set[int]] = [set() for _ in insts]
        self._steps = np.zeros(len(insts), dtype=int)
        ego_cls = _ego_class()
        for i, (inst, pose, v) in enumerate(zip(insts, poses, speeds, strict=True)):
            sc = scenarios[inst.scenario]
            rng = np.random.RandomState([seed, inst.scenario, i])
            road = Road(network=sc.sim, np_random=rng, record_history=False)
            ego = ego_cls(
                road,
                self._centre(pose),
                float(pose[2]),
                float(v),
                vehicle.length_m,
                vehicle.width_m,
                vehicle.max_speed_mps,
            )
            ego.collidable = False  # contacts are counted here, not crashed by highway-env
            road.vehicles.append(ego)
            self._spawn_traffic(road, inst.route, inst.start_s, float(v), rng, IDMVehicle)
            self.roads.append(road)
            self.egos.append(ego)

    def _centre(self, pose: np.ndarray) -> np.ndarray:
        return np.array([pose[0] + self.back * np.cos(pose[2]), pose[1] + self.back * np.sin(pose[2])])

    def _spawn_traffic(self, road, route: Route, s0: float, v: float, rng, idm_cls) -> None:
        """Traffic on random lanes of the road around the ego's start, at speeds around the ego's."""
        taken = [road.vehicles[0].position]
        tries = 0
        while len(road.vehicles) < self.s.vehicles + 1 and tries < 50 * (self.s.vehicles + 1):
            tries += 1
            xy = route.xy_at(s0 + rng.uniform(-200.0, 600.0))
            frm, to, _k = road.network.get_closest_lane_index(xy)
            k = int(rng.randint(len(road.network.graph[frm][to])))
            lane = road.network.get_lane((frm, to, k))
            lon, _lat = lane.local_coordinates(xy)
            if not 0.0 <= lon <= lane.length:
                continue
            pos = lane.position(lon, 0.0)
            if min(np.linalg.norm(pos - t) for t in taken) < _SPAWN_GAP_M:
                continue
            target = v * rng.uniform(self.s.traffic_speed_min, self.s.traffic_speed_max)
            other = idm_cls(
                road, pos, lane.heading_at(lon), target, target_lane_index=(frm, to, k), target_speed=target
            )
            road.vehicles.append(other)
            taken.append(pos)

    @property
    def poses(self) -> np.ndarray:
        out = np.empty((len(self.egos), 3))
        for i, e in enumerate(self.egos):
            c, s = np.cos(e.heading), np.sin(e.heading)
            out[i] = (e.position[0] - self.back * c, e.position[1] - self.back * s, e.heading)
        out[:, 2] = (out[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return out

    @property
    def speed(self) -> np.ndarray:
        return np.array([e.speed for e in self.egos], dtype=float)

    def traffic(self, i: int) -> np.ndarray:
        """(M, 3) poses (centre x, y, heading) of instance ``i``'s traffic."""
        return np.array([(*v.position, v.heading) for v in self.roads[i].vehicles[1:]]).reshape(-1, 3)

    def step(self, idx: np.ndarray, steer: np.ndarray, accel: np.ndarray, dt: float) -> np.ndarray:
        p = self.p
        target = np.clip(np.asarray(steer, dtype=float), -p.max_steer_rad, p.max_steer_rad)
        max_delta = p.max_steer_rate_radps * dt
        self.steer[idx] += np.clip(target - self.steer[idx], -max_delta, max_delta)
        kappa = np.tan(self.steer[idx]) / p.wheelbase_m
        beta = np.arcsin(np.clip(kappa * p.length_m / 2, -0.95, 0.95))
        he_steer = np.arctan(2.0 * np.tan(beta))
        accel = np.clip(np.asarray(accel, dtype=float), -p.max_decel_mps2, p.max_accel_mps2)
        h = dt / self.s.substeps
        travelled = np.zeros(len(idx))
        for k, i in enumerate(idx):
            ego, road = self.egos[i], self.roads[i]
            a = float(max(accel[k], -ego.speed / h))  # brake to a stop, never reverse
            ego.action = {"steering": float(he_steer[k]), "acceleration": a}
            for _ in range(self.s.substeps):
                before = ego.position.copy()
                road.act()
                ego.action = {"steering": float(he_steer[k]), "acceleration": a}
                road.step(h)
                travelled[k] += float(np.linalg.norm(ego.position - before))
            self._steps[i] += 1
            self._check_contact(int(i))
        return travelled

    def _check_contact(self, i: int) -> None:
        from highway_env import utils

        ego = self.egos[i]
        touching = set()
        for j, other in enumerate(self.roads[i].vehicles[1:]):
            if np.linalg.norm(other.position - ego.position) > _CONTACT_M:
                continue
            hit, _will, _t = utils.are_polygons_intersecting(
                ego.polygon(), other.polygon(), np.zeros(2), np.zeros(2)
            )
            if hit:
                touching.add(j)
                if j not in self._contact[i]:
                    self.collisions.append(
                        Collision(
                            i, int(self._steps[i]), *map(float, ego.position), float(other.speed), ego.speed
                        )
                    )
        self._contact[i] = touching

    def reset(self, i: int, pose: np.ndarray) -> None:
        ego = self.egos[i]
        ego.position = self._centre(pose)
        ego.heading = float(pose[2])
        ego.action = {"steering": 0.0, "acceleration": 0.0}
        ego.on_state_update()
        self.steer[i] = 0.0

    def finite(self) -> np.ndarray:
        return np.array(
            [np.isfinite([*e.position, e.heading, e.speed]).all() for e in self.egos], dtype=bool
        ) & np.isfinite(self.steer)


def highway_env_dynamics(scenarios: list[Scenario], insts: list[Instance], vehicle, settings, seed: int = 0):
    """The loop's dynamics factory for highway-env: (start poses, speeds) -> HighwayEnvDynamics."""
    return lambda poses, speeds: HighwayEnvDynamics(scenarios, insts, poses, speeds, vehicle, settings, seed)


# -- the backend ------------------------------------------------------------------------------------------


@dataclass
class HighwayEnvSettings:
    """highway-env's roads, traffic and ego dynamics (``pip install -e '.[sim]'``)."""

    _target_: str = "e2e_scale.sim.highway.HighwayEnvSettings"
    name: str = "highway_env"
    scenarios: list[str] = field(default_factory=lambda: ["circuit", "winding"])  # circuit|winding|straight
    lanes: int = 3  # lanes per direction [count]
    lane_width_m: float = 3.75  # [m]
    speed_mps: float = 25.0  # ego cruise speed, the oracle's and the route's [m/s]
    curve_radius_m: float = 350.0  # radius of the circuit's half circles; the winding road's mean radius [m]
    straight_m: float = 800.0  # length of the circuit's straights; the winding road's longest straight [m]
    vehicles: int = 6  # traffic vehicles per instance [count]
    traffic_speed_min: float = 1.0  # traffic target speed, lowest, as a multiple of the ego's [-]
    traffic_speed_max: float = 1.2  # ... highest [-]
    substeps: int = 1  # highway-env integration steps per control step [count]

    def check(self, loop: DictConfig) -> None:
        require_highway_env()
        unknown = [s for s in self.scenarios if s not in HIGHWAY_ENV_SCENARIOS]
        if unknown or not self.scenarios:
            raise UserError(
                f"closed_loop.sim.scenarios={list(self.scenarios)}: choose from "
                f"{', '.join(HIGHWAY_ENV_SCENARIOS)}"
            )
        bad = self.lanes < 1 or self.vehicles < 0 or self.substeps < 1
        if bad or self.speed_mps <= 0 or self.curve_radius_m <= 0:
            raise UserError(
                "closed_loop.sim (highway_env): need lanes >= 1, vehicles >= 0, substeps >= 1, "
                "speed_mps > 0, curve_radius_m > 0"
            )
        if self.curve_radius_m <= self.lanes * self.lane_width_m:
            raise UserError(
                f"closed_loop.sim.curve_radius_m={self.curve_radius_m}: must exceed the road's width "
                f"({self.lanes} x {self.lane_width_m} m)"
            )

    def build(self, loop: DictConfig, vehicle: VehicleParams) -> tuple[list, list, DynamicsFactory]:
        c = loop
        scs = [
            highway_env_scenario(
                name,
                self,
                float(c.length_km),
                int(c.map_seed),
                int(c.instances),
                str(c.daylight),
                str(c.surface),
            )
            for name in self.scenarios
        ]
        insts = [i for k, sc in enumerate(scs) for i in highway_env_instances(sc, k, int(c.instances), self)]
        return scs, insts, highway_env_dynamics(scs, insts, vehicle, self, int(c.map_seed))


SIM = HighwayEnvSettings  # offered as closed_loop/sim=highway_env (backends.SIMS)
