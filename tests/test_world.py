"""Geometry of the synthetic world that can fail: lanes, the driver, turns, lane changes, ODD."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from e2e_scale.geo.frames import local_to_wgs84, wgs84_to_local
from e2e_scale.geo.odd_classes import daylight_class, solar_elevation_deg
from e2e_scale.logs.io import load_vector_map, save_vector_map
from e2e_scale.world.driving import plan_route, route_length_for, simulate_drive
from e2e_scale.world.geography import REGIONS
from e2e_scale.world.network import LANE_WIDTH_M, to_vector_map
from e2e_scale.world.region import build_region_network
from e2e_scale.world.sessions import plan_sessions


@pytest.fixture(scope="module")
def hub_network():
    return build_region_network(REGIONS[0], True, np.random.default_rng(7))


@pytest.fixture(scope="module")
def drives(hub_network):
    """A few sessions in every district of a hub region."""
    rng = np.random.default_rng(11)
    out = []
    for district in hub_network.districts.values():
        for _ in range(2):
            route = plan_route(
                hub_network, district, route_length_for(150, hub_network, district), 0.4, 2.0, rng
            )
            out.append((route, simulate_drive(hub_network, route, 150, 10.0, 0.15, 0.06, rng)))
    return out


def test_lanes_are_finely_sampled_and_no_lane_is_a_dead_end(hub_network):
    for lane in hub_network.lanes.values():
        assert np.linalg.norm(np.diff(lane.center, axis=0), axis=1).max() <= 1.0 + 1e-6
        assert lane.next, lane.id
        assert len(lane.left) == len(lane.center) == len(lane.right)


def test_neighbours_run_in_the_same_direction(hub_network):
    checked = 0
    for lane in hub_network.lanes.values():
        for nb in (lane.left_neighbor, lane.right_neighbor):
            if nb is None:
                continue
            other = hub_network.lanes[nb]
            d0 = np.diff(lane.center, axis=0).mean(axis=0)
            d1 = np.diff(other.center, axis=0).mean(axis=0)
            assert d0 @ d1 > 0.9 * np.linalg.norm(d0) * np.linalg.norm(d1)
            gap = np.linalg.norm(lane.center[len(lane.center) // 2] - other.center[len(other.center) // 2])
            assert gap == pytest.approx(LANE_WIDTH_M, abs=0.05)
            checked += 1
    assert checked > 100


def test_the_driver_stays_in_its_lane_except_during_lane_changes(hub_network, drives):
    for _route, drive in drives:
        in_change = np.zeros(len(drive.x), dtype=bool)
        for m in drive.maneuvers:
            if m["kind"].startswith("lane_change"):
                in_change[m["start_state"] : m["end_state"] + 1] = True
        lines = {lid: shapely.LineString(hub_network.lanes[lid].center) for lid in set(drive.lane_id)}
        dist = shapely.distance(shapely.points(drive.x, drive.y), [lines[lid] for lid in drive.lane_id])
        margin = LANE_WIDTH_M / 2 - 0.9  # half a car's width stays inside the lane
        assert np.all(dist[~in_change] < margin), float(dist[~in_change].max())


def test_lane_changes_land_in_the_neighbour_lane(hub_network, drives):
    seen = 0
    for _route, drive in drives:
        for m in drive.maneuvers:
            if not m["kind"].startswith("lane_change"):
                continue
            side = "left" if m["kind"] == "lane_change_left" else "right"
            assert getattr(hub_network.lanes[m["from_lane"]], f"{side}_neighbor") == m["to_lane"]
            assert drive.lane_id[m["end_state"]] == m["to_lane"]
            p = shapely.Point(drive.x[m["end_state"]], drive.y[m["end_state"]])
            assert shapely.LineString(hub_network.lanes[m["to_lane"]].center).distance(p) < 0.9
            seen += 1
    assert seen > 0


def test_turns_leave_through_a_successor_lane(hub_network, drives):
    seen = 0
    for _route, drive in drives:
        for m in drive.maneuvers:
            if not m["kind"].startswith("turn"):
                continue
            connectors = [
                c for c in hub_network.lanes[m["from_lane"]].next if m["to_lane"] in hub_network.lanes[c].next
            ]
            assert connectors, m
            assert hub_network.lanes[connectors[0]].turn == m["kind"].removeprefix("turn_")
            assert (m["angle_deg"] > 30) if m["kind"] == "turn_left" else (m["angle_deg"] < -30)
            after = m["end_state"] + 5
            if after < len(drive.x):
                assert drive.lane_id[after] in (m["to_lane"], *hub_network.lanes[m["to_lane"]].next)
            seen += 1
    assert seen > 0


def test_vector_map_round_trip_and_trajdata_lookups(tmp_path, hub_network):
    vec_map = to_vector_map(hub_network, "synthetic:berlin")
    save_vector_map(vec_map, tmp_path / "m.pb")
    back = load_vector_map(tmp_path / "m.pb")
    assert len(back.lanes) == len(hub_network.lanes)
    lane = next(iter(hub_network.lanes.values()))
    assert back.get_road_lane(lane.id).next_lanes == set(lane.next)
    back.compute_search_indices()
    probe = lane.center[len(lane.center) // 2]
    assert back.get_closest_lane(np.array([*probe, 0.0])).id in {lane.id, *(lane.left_neighbor or "",)}


def test_latlon_conversion_round_trips():
    lat, lon = local_to_wgs84(np.array([1000.0]), np.array([-2000.0]), 52.52, 13.405)
    assert lat[0] == pytest.approx(52.52 - 2000 / 111_195, abs=1e-4)
    x, y = wgs84_to_local(lat, lon, 52.52, 13.405)
    assert x[0] == pytest.approx(1000.0, abs=1e-6) and y[0] == pytest.approx(-2000.0, abs=1e-6)


def test_solar_elevation_classes():
    times = np.array(["2024-06-21T11:00", "2024-12-21T23:00", "2024-03-20T17:45"], dtype="datetime64[s]")
    elev = solar_elevation_deg(times, 52.52, 13.405)
    assert elev[0] > 55 and elev[1] < -40
    assert list(daylight_class(elev))[:2] == ["day", "night"]
    assert list(daylight_class(np.array([-3.0, 5.0, -7.0]))) == ["twilight", "day", "night"]


def test_session_plan_is_deterministic_and_follows_the_road_type_mix():
    kwargs = dict(
        hours=20.0,
        n_regions=24,
        hub_regions=3,
        hub_share=0.45,
        session_minutes=(3.0, 9.0),
        road_type_mix={"motorway": 0.36, "urban": 0.52, "residential": 0.08, "rural": 0.04},
        daylight_mix={"day": 0.84, "night": 0.09, "twilight": 0.07},
        surface_mix={"dry": 0.7, "wet": 0.25, "snow": 0.05},
        year=2024,
    )
    a, hubs = plan_sessions(seed=1, **kwargs)
    b, _ = plan_sessions(seed=1, **kwargs)
    assert [p.session_id for p in a] == [p.session_id for p in b] and len(hubs) == 3
    total = sum(p.duration_s for p in a)
    for road_type, share in kwargs["road_type_mix"].items():
        got = sum(p.duration_s for p in a if p.road_type == road_type) / total
        assert got == pytest.approx(share, abs=0.02)
    assert all(p.road_type == "urban" for p in a if p.hub)
