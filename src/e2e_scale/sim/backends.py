"""Closed-loop simulator backends: one structured config node per backend, the node is the backend.

A backend is a dataclass registered in Hydra's ConfigStore under the group ``closed_loop/sim`` (as Hydra's
own submitit launcher registers its launchers): its fields are its settings, written once, its ``_target_``
names the class, and ``closed_loop/sim=<name>`` picks it. It answers two questions for the closed-loop
stage: are its settings sound (:meth:`check`), and which scenarios, instances and dynamics does a run
drive (:meth:`build`; dynamics None means our kinematic bicycle). Adding a backend is one module with such a
dataclass and one ``ConfigStore.store`` line; nothing in the stage changes.

Only the fields besides ``_target_`` and ``name`` enter the closed-loop key, under the backend's name, so a
setting of another backend never changes a run's key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError

if TYPE_CHECKING:
    from e2e_scale.sim.loop import DynamicsFactory
    from e2e_scale.sim.scenarios import Instance, Scenario
    from e2e_scale.sim.vehicle import VehicleParams

GROUP = "closed_loop/sim"


class Backend(Protocol):
    name: str

    def check(self, loop: DictConfig) -> None: ...

    def build(
        self, loop: DictConfig, vehicle: VehicleParams
    ) -> tuple[list[Scenario], list[Instance], DynamicsFactory | None]: ...


@dataclass
class WorldSim:
    """The synthetic world's motorway and rural rings (and urban grids) on our kinematic bicycle."""

    _target_: str = "e2e_scale.sim.backends.WorldSim"
    name: str = "world"

    def check(self, loop: DictConfig) -> None:
        from e2e_scale.sim.scenarios import SCENARIOS

        unknown = [s for s in loop.scenarios if s not in SCENARIOS]
        if unknown or not loop.scenarios:
            hint = ""
            if set(unknown) & {"circuit", "winding", "straight"}:
                hint = " (highway-env's roads: closed_loop/sim=highway_env and closed_loop.sim.scenarios)"
            raise UserError(
                f"closed_loop.scenarios={list(loop.scenarios)}: choose from {', '.join(SCENARIOS)}{hint}"
            )

    def build(self, loop: DictConfig, vehicle: VehicleParams) -> tuple[list, list, None]:
        from e2e_scale.sim.scenarios import instances, world_scenario

        c = loop
        scs = [
            world_scenario(
                name,
                int(c.region),
                int(c.map_seed),
                float(c.ring_scale),
                float(c.length_km),
                c.speed_mps,
                str(c.daylight),
                str(c.surface),
            )
            for name in c.scenarios
        ]
        insts = [inst for k, sc in enumerate(scs) for inst in instances(sc, k, int(c.instances))]
        return scs, insts, None


@dataclass
class HighwayEnvSettings:
    """highway-env's roads, traffic and ego dynamics (``pip install -e '.[sim]'``)."""

    _target_: str = "e2e_scale.sim.backends.HighwayEnvSettings"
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
        from e2e_scale.sim import highway

        highway.require_highway_env()
        unknown = [s for s in self.scenarios if s not in highway.HIGHWAY_ENV_SCENARIOS]
        if unknown or not self.scenarios:
            raise UserError(
                f"closed_loop.sim.scenarios={list(self.scenarios)}: choose from "
                f"{', '.join(highway.HIGHWAY_ENV_SCENARIOS)}"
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
        from e2e_scale.sim import highway

        c = loop
        scs = [
            highway.highway_env_scenario(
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
        insts = [
            i
            for k, sc in enumerate(scs)
            for i in highway.highway_env_instances(sc, k, int(c.instances), self)
        ]
        return scs, insts, highway.highway_env_dynamics(scs, insts, vehicle, self, int(c.map_seed))


def register(name: str, node: type) -> None:
    """Offer ``node`` (a backend dataclass) as ``closed_loop/sim=<name>``."""
    ConfigStore.instance().store(group=GROUP, name=name, node=node)


register("world", WorldSim)
register("highway_env", HighwayEnvSettings)


def backend_of(loop: DictConfig) -> Backend:
    """The backend object of ``closed_loop.sim`` (its node instantiated); one line for a bare string."""
    node = loop.sim
    if not OmegaConf.is_config(node) or "_target_" not in node:
        options = ", ".join(sorted(n.removesuffix(".yaml") for n in ConfigStore.instance().list(GROUP)))
        raise UserError(
            f"closed_loop.sim={node}: the simulator is a config group; choose it with closed_loop/sim=<name> "
            f"({options})"
        )
    from hydra.utils import instantiate

    try:
        return instantiate(node, _convert_="all")
    except Exception as err:  # an unknown _target_ or a field the class does not take
        raise UserError(f"closed_loop.sim: cannot build backend {node.get('_target_')}: {err}") from None


def key_of(loop: DictConfig) -> dict[str, Any]:
    """The backend's part of the closed-loop key: ``sim`` its name, its own settings under that name."""
    node = OmegaConf.to_container(loop.sim, resolve=True) if OmegaConf.is_config(loop.sim) else {}
    if not isinstance(node, dict):
        return {"sim": str(loop.sim)}
    name = str(node.pop("name", "?"))
    node.pop("_target_", None)
    return {"sim": name, **({name: node} if node else {})}
