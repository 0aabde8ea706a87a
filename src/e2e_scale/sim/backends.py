"""Closed-loop simulator backends: one structured config node per backend, the node is the backend.

A backend is a dataclass registered in Hydra's ConfigStore under the group ``closed_loop/sim`` (as Hydra's
own submitit launcher registers its launchers): its fields are its settings, written once, its ``_target_``
names the class, and ``closed_loop/sim=<name>`` picks it. It answers two questions for the closed-loop
stage: are its settings sound (:meth:`check`), and which scenarios, instances and dynamics does a run
drive (:meth:`build`; dynamics None means our kinematic bicycle). Adding a backend is one module with such a
dataclass and one ``SIM = <the dataclass>`` line, named in :data:`SIMS` or declared under the entry-point
group ``e2e_scale.sims`` by another package; nothing in the stage changes (``sim/highway.py`` is one).

Only the fields besides ``_target_`` and ``name`` enter the closed-loop key, under the backend's name, so a
setting of another backend never changes a run's key.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.plugins import Group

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


#: every closed-loop simulator: this package's modules (each names its dataclass ``SIM``), then the modules
#: other packages declare under the entry-point group ``e2e_scale.sims``
SIMS = Group(
    config_group=GROUP,
    entry_points="e2e_scale.sims",
    attribute="SIM",
    modules=["e2e_scale.sim.backends", "e2e_scale.sim.highway"],
    what="closed-loop simulator",
)
SIM = WorldSim  # offered as closed_loop/sim=world


def backend_of(loop: DictConfig) -> Backend:
    """The backend object of ``closed_loop.sim`` (its node instantiated); one line for a bare string."""
    node = loop.sim
    if not OmegaConf.is_config(node) or "_target_" not in node:
        options = SIMS.choices()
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
