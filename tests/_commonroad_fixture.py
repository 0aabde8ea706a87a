"""A CommonRoad scenario at NGSIM US-101's scale, written with commonroad-io's own writer: one lanelet
network of a straight multi-lane freeway and many vehicles with long trajectories at 10 Hz (CommonRoad's
NGSIM scenarios: dt = 0.1 s). The per-state cost of reading such a file is what an import of recorded
traffic pays; the test fixture (tests/test_import_commonroad.py: 2 vehicles, 7 lanelets) measures mostly the
fixed cost per file. Used by benchmarks/import.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DT = 0.1  # CommonRoad's NGSIM scenarios: 10 Hz [s]
LANE_WIDTH = 3.7  # [m]


def write_freeway(
    path: Path,
    vehicles: int = 100,
    seconds: float = 40.0,
    lanes: int = 6,
    length_m: float = 640.0,
    seed: int = 0,
    dt: float = DT,
) -> int:
    """``vehicles`` cars on ``lanes`` lanes of a ``length_m`` freeway (US-101's study area: 640 m, five lanes
    and an auxiliary one), cut into 4 lanelets per lane with successors and same-direction neighbours; each
    car enters at a random time of the first half and drives at 8-14 m/s, weaving slightly, until it leaves
    the area or the scenario ends, recorded every ``dt`` (highD's CommonRoad scenarios: 0.04 s). Returns the
    number of source states written."""
    from commonroad.common.common_scenario import Location, ScenarioID
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletType
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario, Tag
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    sc = Scenario(dt=dt, scenario_id=ScenarioID(country_id="USA", map_name="US101", map_id=1))
    segments = 4
    seg = length_m / segments

    def lid(i: int, j: int) -> int:
        return 100 * (i + 1) + j + 1

    for i in range(lanes):
        for j in range(segments):
            x = np.linspace(j * seg, (j + 1) * seg, 40)
            c = np.column_stack([x, np.full_like(x, -LANE_WIDTH * i)])
            refs: dict = {}
            if j + 1 < segments:
                refs["successor"] = [lid(i, j + 1)]
            if j:
                refs["predecessor"] = [lid(i, j - 1)]
            if i:
                refs.update(adjacent_left=lid(i - 1, j), adjacent_left_same_direction=True)
            if i + 1 < lanes:
                refs.update(adjacent_right=lid(i + 1, j), adjacent_right_same_direction=True)
            half = [0, LANE_WIDTH / 2]
            sc.add_objects(
                Lanelet(c + half, c, c - half, lid(i, j), lanelet_type={LaneletType.HIGHWAY}, **refs)
            )
    sc.lanelet_network.location = Location(gps_latitude=34.1355, gps_longitude=-118.3611)  # US-101, LA
    rng = np.random.default_rng(seed)
    shape = RectObstacleShape(width=1.8, length=4.5)
    horizon = round(seconds / dt)
    states = 0
    for k in range(vehicles):
        lane, v, t0 = k % lanes, 8.0 + 6.0 * rng.random(), int(rng.integers(0, horizon // 2))
        steps = int(min(horizon - t0, (length_m - 10.0) / v / dt))
        x = 2.0 + v * dt * np.arange(steps)
        y = -LANE_WIDTH * lane + 0.2 * np.sin(np.arange(steps) * dt / 3.0 + k)
        yaw = np.arctan2(np.gradient(y), np.gradient(x))
        first = InitialState(
            position=np.array([x[0], y[0]]),
            orientation=float(yaw[0]),
            velocity=v,
            time_step=t0,
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        rest = [
            CustomState(
                position=np.array([x[i], y[i]]), orientation=float(yaw[i]), velocity=v, time_step=t0 + i
            )
            for i in range(1, steps)
        ]
        prediction = TrajectoryPrediction(Trajectory(t0 + 1, rest), shape)
        sc.add_objects(DynamicObstacle(1000 + k, ObstacleType.CAR, shape, first, prediction))
        states += steps
    write_xml(sc, path, "e2e-scale benchmarks", "NGSIM US-101 scale (synthetic)", {Tag.HIGHWAY})
    return states


def write_xml(scenario, path: Path, author: str, source: str, tags: set) -> None:
    """``scenario`` as a CommonRoad XML file at ``path``, written by commonroad-io's own writer."""
    from commonroad.common.file_writer import CommonRoadFileWriter
    from commonroad.common.util import FileFormat
    from commonroad.common.writer.file_writer_interface import OverwriteExistingFile
    from commonroad.planning.planning_problem import PlanningProblemSet

    writer = CommonRoadFileWriter(
        scenario,
        PlanningProblemSet(),
        author=author,
        affiliation="e2e-scale",
        source=source,
        tags=tags,
        file_format=FileFormat.XML,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
