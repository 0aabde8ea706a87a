"""The handcrafted CommonRoad scenario of the import tests, written with commonroad-io's own writer: a
turn-only lanelet with a single successor, parallel lanelets without adjacency, an oncoming neighbour link, a
sidewalk, a successor outside the map (a crop), and a 25 Hz time step."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from _commonroad_fixture import write_xml

DT = 0.04  # 25 Hz, NGSIM/highD-like, not the log format's 10 Hz
ORIGIN = (34.14, -118.36)
SPEED = 10.0


def _arc(center: tuple[float, float], radius: float, a0: float, a1: float, n: int = 20) -> np.ndarray:
    a = np.linspace(a0, a1, n)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def _line(p0: tuple[float, float], p1: tuple[float, float], n: int = 20) -> np.ndarray:
    return np.column_stack([np.linspace(p0[0], p1[0], n), np.linspace(p0[1], p1[1], n)])


def _bounds(center: np.ndarray, half: float = 1.75) -> tuple[np.ndarray, np.ndarray]:
    d = np.gradient(center, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return center + half * normal, center - half * normal


def _drive(path: np.ndarray, speed: float, seconds: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions and orientations every DT along ``path`` at ``speed``."""
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    length = s[-1] if seconds is None else min(s[-1], speed * seconds)
    at = np.arange(0.0, length, speed * DT)
    xy = np.column_stack([np.interp(at, s, path[:, 0]), np.interp(at, s, path[:, 1])])
    d = np.gradient(xy, axis=0)
    return xy, np.arctan2(d[:, 1], d[:, 0])


JUNCTION_AT = (400.0, 300.0)  # the junction's centre in the scenario's frame [m]
JUNCTION_BOX_M = 12.0  # the junction box's half-width [m]


def junction_lanelets(first_id: int = 1000) -> list:
    """A four-arm junction of two lanes each way (tests/_junction_geometry.py) as CommonRoad lanelets: the
    arms cut into two lanelets each, the turns and straight ways across the box as intersection lanelets,
    same-direction neighbours adjacent with ``adjacent_*_same_direction`` true, each inner lanelet's
    oncoming one adjacent on its left with it false (as CommonRoad's urban scenarios link them)."""
    from commonroad.scenario.lanelet import Lanelet, LaneletType

    from _junction_geometry import bounds, four_arm

    lanes = four_arm(JUNCTION_AT, JUNCTION_BOX_M, 90.0, pieces=2)
    ids = {lane.id: first_id + i for i, lane in enumerate(lanes)}
    out = []
    for lane in lanes:
        left, right = bounds(lane.center)
        refs: dict = {"successor": [ids[n] for n in lane.next], "predecessor": [ids[p] for p in lane.prev]}
        if lane.left is not None:
            refs.update(adjacent_left=ids[lane.left], adjacent_left_same_direction=True)
        elif lane.oncoming is not None:
            refs.update(adjacent_left=ids[lane.oncoming], adjacent_left_same_direction=False)
        if lane.right is not None:
            refs.update(adjacent_right=ids[lane.right], adjacent_right_same_direction=True)
        kind = {LaneletType.INTERSECTION} if lane.connector else {LaneletType.URBAN}
        out.append(Lanelet(left, lane.center, right, ids[lane.id], lanelet_type=kind, **refs))
    return out


def write_scenario(path: Path, junction: bool = False) -> None:
    """The scenario at ``path``; with ``junction``, its network holds a four-arm junction too
    (:func:`junction_lanelets`)."""
    from commonroad.common.common_scenario import Location, ScenarioID
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletType
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario, Tag
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    sc = Scenario(dt=DT, scenario_id=ScenarioID(country_id="USA", map_name="Fixture", map_id=1))
    centers = {
        1: _line((0, 0), (100, 0)),  # east; successors 3 (left turn) and 5 (straight)
        2: _line((0, -3.5), (100, -3.5)),  # parallel to 1, no adjacency; successor 99 is outside the map
        3: _arc((100, 20), 20, -np.pi / 2, 0.0)[:, ::-1] * [1, 1],  # placeholder, replaced below
        4: _line((100, 3.5), (0, 3.5)),  # oncoming, linked to 1 as its (opposite-direction) neighbour
        5: _line((100, 0), (200, 0)),
        6: _line((120, 20), (120, 80)),
        7: _line((0, -7.0), (100, -7.0)),  # a sidewalk
    }
    centers[3] = _arc((100, 20), 20, -np.pi / 2, 0.0)  # from (100, 0) turning left to (120, 20)
    refs = {
        1: {"successor": [3, 5], "adjacent_left": 4, "adjacent_left_same_direction": False},
        2: {"successor": [99]},
        3: {"predecessor": [1], "successor": [6]},  # turn-only: a single successor
        4: {"adjacent_left": 1, "adjacent_left_same_direction": False},
        5: {"predecessor": [1]},
        6: {},  # predecessor 3 left for the importer to complete
        7: {},
    }
    for lid, c in centers.items():
        left, right = _bounds(c)
        kind = {LaneletType.SIDEWALK} if lid == 7 else {LaneletType.URBAN}
        sc.add_objects(Lanelet(left, c, right, lid, lanelet_type=kind, **refs[lid]))
    if junction:
        for lanelet in junction_lanelets():
            sc.add_objects(lanelet)
    sc.lanelet_network.location = Location(gps_latitude=ORIGIN[0], gps_longitude=ORIGIN[1])
    shape = RectObstacleShape(width=1.8, length=4.5)
    turn = np.concatenate([centers[1], centers[3][1:], centers[6][1:]])
    drives = {
        10: (ObstacleType.CAR, *_drive(turn, SPEED)),
        11: (ObstacleType.CAR, *_drive(centers[2], SPEED, seconds=8.0)),
        12: (ObstacleType.PEDESTRIAN, *_drive(centers[7], 1.4, seconds=5.0)),
        13: (ObstacleType.TRUCK, *_drive(centers[5], SPEED, seconds=0.5)),
    }
    for oid, (kind, xy, yaw) in drives.items():
        first = InitialState(
            position=xy[0],
            orientation=yaw[0],
            velocity=SPEED,
            time_step=0,
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        rest = [
            CustomState(position=xy[i], orientation=yaw[i], velocity=SPEED, time_step=i)
            for i in range(1, len(xy))
        ]
        sc.add_objects(
            DynamicObstacle(oid, kind, shape, first, TrajectoryPrediction(Trajectory(1, rest), shape))
        )
    write_xml(sc, path, "e2e-scale tests", "handcrafted", {Tag.URBAN})
