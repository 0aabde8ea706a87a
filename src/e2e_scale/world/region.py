"""One region's road network: urban grids, residential grids, a motorway ring and a rural ring."""

from __future__ import annotations

import numpy as np

from e2e_scale.world.geography import Region
from e2e_scale.world.network import Network, add_grid_district, add_ring_district

URBAN_SPEED_MPS = 50 / 3.6
RESIDENTIAL_SPEED_MPS = 30 / 3.6
RURAL_SPEED_MPS = 80 / 3.6


def build_region_network(
    region: Region, is_hub: bool, rng: np.random.Generator, ring_scale: float = 1.0, hub_grid_nodes: int = 7
) -> Network:
    """Districts far apart (km), so only sessions of the same district can share H3 cells.

    A hub region has one large central grid that many sessions drive (the large session clusters);
    every region has a few small grids, a residential grid or two, a motorway ring and a rural ring.
    """
    net = Network()
    n_urban = int(rng.integers(1, 4))
    x = 0.0
    if is_hub:
        add_grid_district(
            net,
            "center",
            np.array([x, 0.0]),
            hub_grid_nodes,
            hub_grid_nodes,
            130.0,
            2,
            "urban",
            URBAN_SPEED_MPS,
            float(rng.uniform(0, np.pi / 2)),
        )
        x += 3000.0
    for k in range(n_urban):
        nx, ny = int(rng.integers(3, 5)), int(rng.integers(3, 5))
        add_grid_district(
            net,
            f"urban{k}",
            np.array([x, 0.0]),
            nx,
            ny,
            float(rng.uniform(110, 150)),
            int(rng.integers(1, 3)),
            "urban",
            URBAN_SPEED_MPS,
            float(rng.uniform(0, np.pi / 2)),
        )
        x += 2500.0
    for k in range(int(rng.integers(1, 3))):
        nx, ny = int(rng.integers(3, 5)), int(rng.integers(3, 5))
        add_grid_district(
            net,
            f"resid{k}",
            np.array([k * 2500.0, 3500.0]),
            nx,
            ny,
            float(rng.uniform(70, 90)),
            1,
            "residential",
            RESIDENTIAL_SPEED_MPS,
            float(rng.uniform(0, np.pi / 2)),
        )
    radius = float(rng.uniform(1500, 2500)) * ring_scale
    add_ring_district(
        net,
        "motorway",
        np.array([0.0, -4500.0 - radius]),
        radius,
        0.15,
        3 if is_hub else int(rng.integers(2, 4)),
        "motorway",
        region.speed_kph_motorway / 3.6,
        180.0,
        rng,
    )
    radius_rural = float(rng.uniform(1000, 1600)) * ring_scale
    add_ring_district(
        net,
        "rural",
        np.array([-5000.0 - 1.3 * radius_rural, 0.0]),
        radius_rural,
        0.25,
        1,
        "rural",
        RURAL_SPEED_MPS,
        150.0,
        rng,
    )
    return net
