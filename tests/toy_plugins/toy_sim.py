"""A toy closed-loop simulator (``closed_loop/sim=toy``): the synthetic world's rural ring alone, at a size
of its own. One module: its settings dataclass and its ``SIM`` line; a package offers it with
``[project.entry-points."e2e_scale.sims"] toy = "toy_sim"``."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import DictConfig

from e2e_scale.errors import UserError


@dataclass
class ToySim:
    """The world's rural ring only, at a size of its own (a toy backend)."""

    _target_: str = "toy_sim.ToySim"
    name: str = "toy"
    ring_scale: float = 0.3  # the ring's size against the world's [factor]

    def check(self, loop: DictConfig) -> None:
        if self.ring_scale <= 0:
            raise UserError(f"closed_loop.sim.ring_scale={self.ring_scale}: need > 0")

    def build(self, loop: DictConfig, vehicle) -> tuple[list, list, None]:
        from e2e_scale.sim.scenarios import instances, world_scenario

        sc = world_scenario("rural", 0, 0, self.ring_scale, float(loop.length_km), None, "day", "dry")
        return [sc], instances(sc, 0, int(loop.instances)), None


SIM = ToySim  # offered as closed_loop/sim=toy
