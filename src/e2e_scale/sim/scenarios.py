"""Closed-loop scenarios from the synthetic world's own maps (``sim=world``).

The paper's two highway lane-keeping scenarios are the region's motorway ring (several lanes, wide curves)
and its rural ring (one lane each way, tighter curves), driven for a configurable length with no traffic.
``urban`` is the region's first street grid on random routes whose turns reach the model as navigation
commands (optional, not in the default list: the paper's closed-loop scenarios are lane keeping). The
oracle drives it without failure since the drivable area fills the gaps between junction lanes
(``road.fill_gaps``); its tightest right turns (6.7 m radius) leave the footprint ~0.25 m of margin.
Each scenario owns the district's VectorMap, the renderer's Scene (built on first use, it costs ~0.5 s),
the drivable area and one route per instance (instances start at different places and lanes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.sim.road import DrivableArea, Route, lane_chain, route_from_lanes
from e2e_scale.world.geography import REGIONS
from e2e_scale.world.network import Network, to_vector_map
from e2e_scale.world.region import build_region_network

HIGHWAY_SCENARIOS = {"motorway": "motorway", "rural": "rural"}  # scenario name -> district of the region
URBAN_SCENARIOS = {"urban": "urban0"}  # a street grid driven by route commands (turns at intersections)
SCENARIOS = (*HIGHWAY_SCENARIOS, *URBAN_SCENARIOS)
LATERAL_MPS2 = 2.0  # the route's speed cap in curves and turns: this lateral acceleration [m/s^2]
BRAKE_MPS2 = 2.0  # ... and braking for them at this deceleration [m/s^2]
ROUTE_MARGIN_M = 200.0  # the route runs this far past the scenario's end, for look-ahead [m]


@dataclass
class Scenario:
    name: str
    network: Network
    vec_map: object
    road_types: dict[str, str]
    drivable: DrivableArea
    speed_mps: float
    length_m: float
    daylight: str = "day"
    surface: str = "dry"
    seed: int = 0
    sim: object = field(default=None, repr=False)  # the backend's own road (highway-env: its RoadNetwork)
    _scene: object = field(default=None, repr=False)

    @classmethod
    def on_network(cls, name: str, network: Network, map_name: str, **rest) -> Scenario:
        """A scenario on ``network``: its VectorMap, road types and drivable area derived from it."""
        vec_map = to_vector_map(network, map_name)
        return cls(
            name=name,
            network=network,
            vec_map=vec_map,
            road_types={lid: lane.road_type for lid, lane in network.lanes.items()},
            drivable=DrivableArea.from_vector_map(vec_map, name),
            **rest,
        )

    @property
    def scene(self):
        """The renderer's precomputed geometry of this map (built once, on first use)."""
        if self._scene is None:
            from e2e_scale.world.scene import Scene

            self._scene = Scene.from_vector_map(self.vec_map, self.road_types, seed=self.seed)
        return self._scene


@dataclass
class Instance:
    """One drive through a scenario: the route it follows and where it starts on it."""

    scenario: int  # index into the scenario list
    route: Route
    start_s: float = 0.0


def district_network(net: Network, district: str) -> Network:
    if district not in net.districts:
        raise UserError(f"closed-loop scenario {district}: the world's region has no such district")
    d = net.districts[district]
    return Network({lid: net.lanes[lid] for lid in d.lane_ids}, {district: d})


def world_scenario(
    name: str,
    region: int,
    map_seed: int,
    ring_scale: float,
    length_km: float,
    speed_mps: float | None,
    daylight: str = "day",
    surface: str = "dry",
) -> Scenario:
    """The motorway or rural ring (lane keeping) or the first street grid (turns) of a synthetic region."""
    if name not in SCENARIOS:
        raise UserError(f"closed_loop.scenarios: unknown scenario {name!r}; choose {', '.join(SCENARIOS)}")
    if not 0 <= region < len(REGIONS):
        raise UserError(f"closed_loop.region={region}: choose 0..{len(REGIONS) - 1}")
    net = build_region_network(
        REGIONS[region], False, np.random.default_rng([map_seed, 1, region]), ring_scale
    )
    sub = district_network(net, {**HIGHWAY_SCENARIOS, **URBAN_SCENARIOS}[name])
    limit = next(iter(sub.lanes.values())).speed_limit_mps
    return Scenario.on_network(
        name,
        sub,
        f"closed_loop:{REGIONS[region].name}_{name}",
        speed_mps=float(speed_mps if speed_mps else limit),
        length_m=float(length_km) * 1000.0,
        daylight=daylight,
        surface=surface,
        seed=map_seed + region,
    )


def instances(scenario: Scenario, index: int, count: int) -> list[Instance]:
    """``count`` drives: on a ring spread over its forward lanes and its length, on a grid random routes."""
    if scenario.name in URBAN_SCENARIOS:
        return _grid_instances(scenario, index, count)
    district = next(iter(scenario.network.districts.values()))
    forward = sorted(
        (lid for lid in district.entry_lanes if ":s" in lid and "f" in lid.rsplit(":", 1)[-1]),
        key=lambda lid: (int(lid.rsplit(":s", 1)[1].split("f")[0]), lid),
    )
    if not forward:
        raise UserError(f"closed-loop scenario {scenario.name}: no lane to start on")
    segments = sorted({lid.rsplit("f", 1)[0] for lid in forward}, key=lambda seg: int(seg.rsplit(":s", 1)[1]))
    lanes_per_dir = max(1, len(forward) // len(segments))
    out = []
    for i in range(count):
        seg = segments[(i * len(segments)) // max(count, 1)]
        start = f"{seg}f{i % lanes_per_dir}"
        chain = lane_chain(scenario.network.lanes, start, scenario.length_m + ROUTE_MARGIN_M)
        out.append(Instance(index, route_from_lanes(scenario.network.lanes, chain), 0.0))
    return out


def _grid_instances(scenario: Scenario, index: int, count: int) -> list[Instance]:
    """Random routes through the grid (seeded by the scenario), with the speed capped in turns."""
    district = next(iter(scenario.network.districts.values()))
    lanes = scenario.network.lanes
    rng = np.random.default_rng([scenario.seed, index])
    out = []
    for _ in range(count):
        lid = district.entry_lanes[int(rng.integers(len(district.entry_lanes)))]
        chain, total = [lid], lanes[lid].length
        while total < scenario.length_m + ROUTE_MARGIN_M and lanes[lid].next:
            lid = sorted(lanes[lid].next)[int(rng.integers(len(lanes[lid].next)))]
            chain.append(lid)
            total += lanes[lid].length
        route = route_from_lanes(lanes, chain)
        route.limit_speed(scenario.speed_mps, LATERAL_MPS2, BRAKE_MPS2)
        out.append(Instance(index, route, 0.0))
    return out
