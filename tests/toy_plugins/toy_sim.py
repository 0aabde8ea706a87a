"""A toy closed-loop simulator (``closed_loop/sim=toy``): one straight lane on our kinematic bicycle. One
module: its settings dataclass and its ``SIM`` line; a package offers it with
``[project.entry-points."e2e_scale.sims"] toy = "toy_sim"``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from omegaconf import DictConfig

from e2e_scale.errors import UserError

VERTEX_SPACING_M = 1.0  # centre-line vertices of the lane, as the world's lanes have them [m]


@dataclass
class ToySim:
    """One straight lane of a width of its own, driven on our kinematic bicycle (a toy backend)."""

    _target_: str = "toy_sim.ToySim"
    name: str = "toy"
    lane_width_m: float = 3.5  # [m]
    speed_mps: float = 15.0  # the oracle's and the route's speed [m/s]

    def check(self, loop: DictConfig) -> None:
        if self.lane_width_m <= 0 or self.speed_mps <= 0:
            raise UserError("closed_loop.sim (toy): need lane_width_m > 0 and speed_mps > 0")

    def build(self, loop: DictConfig, vehicle) -> tuple[list, list, None]:
        from e2e_scale.sim.road import route_from_lanes
        from e2e_scale.sim.scenarios import ROUTE_MARGIN_M, Instance, Scenario
        from e2e_scale.world.network import District, Lane, Network

        length_m = float(loop.length_km) * 1000.0
        x = np.arange(0.0, length_m + ROUTE_MARGIN_M + VERTEX_SPACING_M, VERTEX_SPACING_M)
        centre = np.column_stack([x, np.zeros_like(x)])
        half = np.array([0.0, self.lane_width_m / 2])
        net = Network()
        net.add(Lane("toy", centre, centre + half, centre - half, "rural", self.speed_mps, "toy"))
        net.districts["toy"] = District("toy", "rural", ["toy"], ["toy"])
        common = {"daylight": str(loop.daylight), "surface": str(loop.surface), "seed": int(loop.map_seed)}
        sc = Scenario.on_network(
            "straight", net, "closed_loop:toy", speed_mps=self.speed_mps, length_m=length_m, **common
        )
        route = route_from_lanes(net.lanes, ["toy"])
        return [sc], [Instance(0, route, 0.0) for _ in range(int(loop.instances))], None


SIM = ToySim  # offered as closed_loop/sim=toy
