"""Which sessions the synthetic world drives: where, on which road type, when, and on what surface.

Planned up front from the seed alone (cheap), so the expensive driving and rendering can run per region in
parallel and still give the same world for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2e_scale.geo.odd_classes import daylight_class, solar_elevation_deg
from e2e_scale.world.geography import REGIONS, Region

START_TIME_CANDIDATES = 96  # random start times tried per session to hit its daylight class
SNOW_MONTHS = (1, 2, 3, 11, 12)


@dataclass(frozen=True)
class SessionPlan:
    index: int  # global session number (also seeds its driving)
    session_id: str
    region_index: int
    road_type: str
    hub: bool  # drives the region's heavily used central district
    district_draw: float  # in [0, 1): picks one of the region's districts of this road type
    duration_s: float
    start_time_utc: np.datetime64
    road_surface: str
    daylight_target: str


def _behind(rng: np.random.Generator, mix: dict[str, float], done: dict[str, float], planned_s: float) -> str:
    """A category below its target share of driving time, drawn in proportion to how far below it is.

    Random, so dimensions do not fall into lock-step with each other, yet every category tracks its target.
    """
    names = list(mix)
    total = sum(mix.values())
    deficit = np.array([max(0.0, mix[n] / total * planned_s - done[n]) for n in names])
    if deficit.sum() <= 0:
        return max(names, key=lambda n: mix[n])
    return names[int(rng.choice(len(names), p=deficit / deficit.sum()))]


def _start_time(
    rng: np.random.Generator, region: Region, year: int, daylight: str, snow: bool
) -> np.datetime64:
    """A random UTC start time in ``year`` when the sun's elevation class at the region is ``daylight``."""
    days = rng.integers(0, 365, START_TIME_CANDIDATES)
    if snow:  # snow falls in winter: keep candidates in the snowy months
        months = (np.datetime64(f"{year}-01-01") + days.astype("timedelta64[D]")).astype("datetime64[M]")
        winter = np.isin(months.astype(int) % 12 + 1, SNOW_MONTHS)
        days = np.where(winter, days, rng.integers(0, 59, START_TIME_CANDIDATES))
    seconds = rng.integers(0, 86_400, START_TIME_CANDIDATES)
    times = (
        np.datetime64(f"{year}-01-01T00:00:00", "s")
        + days.astype("timedelta64[D]").astype("timedelta64[s]")
        + seconds.astype("timedelta64[s]")
    )
    classes = daylight_class(solar_elevation_deg(times, region.lat, region.lon))
    hits = np.flatnonzero(classes == daylight)
    return times[hits[0] if len(hits) else 0]


def catalogue_indices(n_regions: int) -> np.ndarray:
    """``n_regions`` regions spread evenly over the catalogue, so a small world still spans countries."""
    return np.linspace(0, len(REGIONS), n_regions, endpoint=False).astype(int)


def plan_sessions(
    seed: int,
    hours: float,
    n_regions: int,
    hub_regions: int,
    hub_share: float,
    session_minutes: tuple[float, float],
    road_type_mix: dict[str, float],
    daylight_mix: dict[str, float],
    surface_mix: dict[str, float],
    year: int,
) -> tuple[list[SessionPlan], list[int]]:
    """Sessions until ``hours`` of driving are planned, and the indices of the hub regions.

    Road type, daylight and surface follow their target shares of driving time: each session draws, per
    dimension, among the categories below their target, so even a small world lands close to the mix;
    durations, regions, districts and start times stay random.
    """
    rng = np.random.default_rng([seed, 0])
    catalogue = catalogue_indices(n_regions)
    hubs = sorted(int(i) for i in rng.choice(catalogue, size=min(hub_regions, n_regions), replace=False))
    done = {
        name: dict.fromkeys(mix, 0.0)
        for name, mix in (("road", road_type_mix), ("daylight", daylight_mix), ("surface", surface_mix))
    }
    plans: list[SessionPlan] = []
    planned_s = 0.0
    while planned_s < hours * 3600.0:
        duration = float(rng.uniform(*session_minutes)) * 60.0
        road_type = _behind(rng, road_type_mix, done["road"], planned_s + duration)
        hub = road_type == "urban" and bool(hubs) and rng.random() < hub_share
        region_index = int(rng.choice(hubs)) if hub else int(rng.choice(catalogue))
        surface = _behind(rng, surface_mix, done["surface"], planned_s + duration)
        daylight = _behind(rng, daylight_mix, done["daylight"], planned_s + duration)
        region = REGIONS[region_index]
        start = _start_time(rng, region, year, daylight, surface == "snow")
        index = len(plans)
        plans.append(
            SessionPlan(
                index,
                f"{region.name}-{index:05d}",
                region_index,
                road_type,
                hub,
                float(rng.random()),
                duration,
                start,
                surface,
                daylight,
            )
        )
        done["road"][road_type] += duration
        done["surface"][surface] += duration
        done["daylight"][daylight] += duration
        planned_s += duration
    return plans, hubs
