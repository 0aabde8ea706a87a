"""`importers.commonroad_compat.fast_states`: commonroad-io's reader with its factory's choice of state class
replayed gives the same scenario, state for state, as the reader alone, for every kind of state a file
can hold (its own state classes, custom states, intervals, shapes as positions), and fails where it fails.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _commonroad_fixture import write_freeway, write_xml
from _commonroad_scenario import write_scenario

pytest.importorskip("commonroad", reason="format=commonroad needs commonroad-io (see docs/importers.md)")

from commonroad.common.file_reader import CommonRoadFileReader
from commonroad.common.reader import file_reader_xml

from e2e_scale.importers import commonroad_compat
from e2e_scale.importers.commonroad_compat import PATCHED, fast_states

STEPS = 30  # states a trajectory of the mixed scenario [count]


def _mixed_scenario(path: Path) -> None:
    """One obstacle per kind of trajectory state the factory tells apart."""
    from commonroad.common.common_scenario import Location, ScenarioID
    from commonroad.common.util import AngleInterval, Interval
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletType
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario, Tag
    from commonroad.scenario.state import CustomState, InitialState, KSState, PMState, STState
    from commonroad.scenario.trajectory import Trajectory

    sc = Scenario(dt=0.1, scenario_id=ScenarioID(country_id="DEU", map_name="Mixed", map_id=1))
    center = np.column_stack([np.linspace(0, 100, 20), np.zeros(20)])
    half = np.array([0.0, 1.75])  # half a lane's width, to the left [m]
    sc.add_objects(Lanelet(center + half, center, center - half, 1, lanelet_type={LaneletType.URBAN}))
    sc.lanelet_network.location = Location(gps_latitude=48.0, gps_longitude=11.0)
    shape = RectObstacleShape(width=1.8, length=4.5)

    def pos(i: int) -> np.ndarray:
        return np.array([float(i), 0.5 * np.sin(i / 5)])

    kinds = {
        1: lambda i: CustomState(position=pos(i), orientation=0.1, velocity=10.0 + i, time_step=i),
        2: lambda i: CustomState(
            position=pos(i), orientation=0.1, velocity=10.0, acceleration=0.2, time_step=i
        ),
        3: lambda i: KSState(
            position=pos(i), steering_angle=0.01 * i, velocity=9.0, orientation=0.0, time_step=i
        ),
        4: lambda i: STState(
            position=pos(i),
            steering_angle=0.0,
            velocity=9.0,
            orientation=0.0,
            slip_angle=0.0,
            yaw_rate=0.0,
            time_step=i,
        ),
        5: lambda i: PMState(position=pos(i), velocity=Interval(8.0, 9.0 + i), velocity_y=0.0, time_step=i),
        6: lambda i: CustomState(  # uncertain: a shape for the position, intervals for the rest
            position=RectObstacleShape(width=2.0, length=4.0),
            orientation=AngleInterval(-0.1, 0.1),
            velocity=Interval(9.0, 11.0),
            time_step=i,
        ),
    }
    for oid, make in ((10 + k, make) for k, make in kinds.items()):
        first = InitialState(
            position=pos(0),
            orientation=0.0,
            velocity=10.0,
            time_step=0,
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        rest = [make(i) for i in range(1, STEPS)]
        sc.add_objects(
            DynamicObstacle(
                oid, ObstacleType.CAR, shape, first, TrajectoryPrediction(Trajectory(1, rest), shape)
            )
        )
    write_xml(sc, path, "e2e-scale tests", "handcrafted", {Tag.URBAN})


def _value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return ("array", v.tolist())
    if hasattr(v, "__dict__"):  # intervals, shapes: their class and fields
        return (type(v).__name__, {k: _value(x) for k, x in sorted(vars(v).items())})
    return v


def _states(path: Path) -> list[tuple[int, list[tuple[str, dict]]]]:
    scenario, _problems = CommonRoadFileReader(str(path)).open(lanelet_assignment=False)
    out = []
    for obstacle in scenario.dynamic_obstacles:
        states = [obstacle.initial_state, *obstacle.prediction.trajectory.state_list]
        out.append(
            (
                obstacle.obstacle_id,
                [(type(s).__name__, {k: _value(v) for k, v in vars(s).items()}) for s in states],
            )
        )
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("compat")
    paths = {
        "fixture": folder / "fixture.xml",
        "freeway": folder / "freeway.xml",
        "mixed": folder / "mixed.xml",
    }
    write_scenario(paths["fixture"])
    write_freeway(paths["freeway"], vehicles=6, seconds=8.0)
    _mixed_scenario(paths["mixed"])
    return paths


@pytest.mark.parametrize("name", ["fixture", "freeway", "mixed"])
def test_replayed_states_equal_the_readers(files: dict[str, Path], name: str) -> None:
    plain = _states(files[name])
    with fast_states():
        fast = _states(files[name])
    assert fast == plain
    if name == "mixed":  # every kind was read as the kind written
        kinds = [states[1][0] for _oid, states in plain]
        # with an acceleration, the factory finds its ExtendedPMState; without, no class matches exactly
        assert kinds == ["CustomState", "ExtendedPMState", "KSState", "STState", "PMState", "CustomState"]
        assert all(len(states) == STEPS for _oid, states in plain)


def test_the_factory_is_asked_once_per_kind_of_state(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    factory = file_reader_xml.StateFactory
    original = factory.__dict__["create_from_xml_node"].__get__(None, factory)
    calls = []

    def counted(cls: type, *args: Any, **kwargs: Any) -> Any:
        calls.append(kwargs.get("is_initial_state", args[2] if len(args) > 2 else False))
        return original(*args, **kwargs)

    monkeypatch.setattr(factory, "create_from_xml_node", classmethod(counted))
    with fast_states():
        _states(files["mixed"])
    non_initial = [c for c in calls if not c]
    assert len(non_initial) == 6  # one per tag sequence, not one per state (6 x 29)


def test_the_factory_is_restored_and_other_versions_read_unpatched(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    factory = file_reader_xml.StateFactory
    before = {name: factory.__dict__[name] for name in PATCHED}
    with fast_states():
        assert factory.__dict__["create_from_xml_node"] is not before["create_from_xml_node"]
    assert {name: factory.__dict__[name] for name in PATCHED} == before
    monkeypatch.setattr(commonroad_compat, "_installed_version", lambda: "1999.1")
    with fast_states():
        assert {name: factory.__dict__[name] for name in PATCHED} == before


def test_a_malformed_state_fails_as_the_reader_fails(files: dict[str, Path], tmp_path: Path) -> None:
    text = files["mixed"].read_text()
    at = [i for i in range(len(text)) if text.startswith("<velocity>", i)][STEPS + 5]  # mid-trajectory
    broken = tmp_path / "broken.xml"
    broken.write_text(
        text[:at] + text[at:].replace("<exact>", "<inexact>", 1).replace("</exact>", "</inexact>", 1)
    )
    with pytest.raises(Exception) as plain:
        _states(broken)
    with pytest.raises(Exception) as fast, fast_states():
        _states(broken)
    assert type(fast.value) is type(plain.value)
