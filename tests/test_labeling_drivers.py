"""Issue #28: labels on real driver behaviour at real intersections (driver models with ground truth).

The drives come from :mod:`e2e_scale.labeling.drivers` on the Karlsruhe Lanelet2 map, on a four-arm
junction of two lanes each way and on the AV2, nuScenes and CommonRoad fixture maps with a four-arm junction
in each dataset's own layout, imported through the format's converter (tests/_junction_maps.py): corner
cutting and wide turns 3-4 m off the connector at its apex, turns into the lane beside the mapped one,
2-4 s waits at the stop line, 4-8 s tracks, straight drives through the junctions and lane changes near
them. The issue's targets are asserted on drives of seeds the labeler was not tuned on
(benchmarks/label_real.py measures them on more).
"""

from __future__ import annotations

import numpy as np
import pytest

from _junction_maps import DATASETS, lane_graph
from e2e_scale.labeling import drive_check, drivers, lanelet2, reasons
from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.geometry import driven_distance
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.labeling.params import LEFT, RIGHT, TURN, LabelParams

P = LabelParams()
OSM = "data/lanelet2/mapping_example.osm"
KARLSRUHE_DRIVES = 120  # drives on the Karlsruhe map
JUNCTION_DRIVES = 100  # drives on the four-arm junction
FIXTURE_DRIVES = 50  # drives on each dataset's fixture map


@pytest.fixture(scope="module")
def karlsruhe(shared_dir):
    path = shared_dir / OSM
    if not path.is_file():
        pytest.skip(f"{path} is absent: the Lanelet2 tests need ../shared/{OSM}")
    return lane_graph_from_vector_map(lanelet2.vector_map(path)[0])


@pytest.fixture(scope="module")
def junction():
    return drivers.urban_intersection()


@pytest.fixture(scope="module", params=DATASETS)
def fixture_map(request, tmp_path_factory):
    """(dataset, the labeler's lane graph of its fixture map with the junction, imported)."""
    pytest.importorskip(request.param, reason=f"format={request.param} needs its reader package")
    return request.param, lane_graph(request.param, tmp_path_factory.mktemp(request.param))


def _targets(rows) -> dict:
    s = drive_check.summary(rows)
    found = sum(rows[f"found_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    true = sum(rows[f"true_{a}"].sum() for a in (TURN, LEFT, RIGHT))
    s["recall_actions"] = found / true
    return s


def test_karlsruhe_drives_meet_the_targets(karlsruhe):
    rows = drive_check.check_drives(karlsruhe, drivers.drives(karlsruhe, KARLSRUHE_DRIVES, seed=21), P)
    s = _targets(rows)
    assert s["true_turn"] > 0.4 * KARLSRUHE_DRIVES and s["straight_drives"] >= 0.15 * KARLSRUHE_DRIVES
    assert s["recall_turn"] >= 0.95 and s["recall_actions"] >= 0.95, s
    assert s["precision_turn"] >= 0.95 and s["false_turn_rate"] <= 0.01, s
    assert s["labelled_share"] >= 0.90, s


def test_urban_junction_drives_meet_the_targets(junction):
    rows = drive_check.check_drives(junction, drivers.drives(junction, JUNCTION_DRIVES, seed=22), P)
    s = _targets(rows)
    assert s["true_turn"] > 0.3 * JUNCTION_DRIVES and s["straight_drives"] >= 0.2 * JUNCTION_DRIVES
    assert s["recall_turn"] >= 0.95 and s["recall_actions"] >= 0.95, s
    assert s["precision_turn"] >= 0.95 and s["false_turn_rate"] <= 0.01, s
    assert min(s["precision_lane_change_left"], s["precision_lane_change_right"]) >= 0.95, s
    assert s["labelled_share"] >= 0.90, s


def test_fixture_map_drives_meet_the_targets(fixture_map):
    name, g = fixture_map
    assert len(drivers.turn_connectors(g)) >= 8 and drivers.lane_change_lanes(g)  # the junction came through
    rows = drive_check.check_drives(g, drivers.drives(g, FIXTURE_DRIVES, seed=23), P)
    s = _targets(rows)
    assert s["true_turn"] >= 20 and s["straight_drives"] >= 10, (name, s)
    assert s["true_lane_change_left"] + s["true_lane_change_right"] >= 5, (name, s)
    assert s["recall_actions"] >= 0.95 and s["turn_side_ok"] >= 0.95, (name, s)
    assert s["precision_turn"] >= 0.95 and s["false_turn_rate"] <= 0.01, (name, s)
    assert s["labelled_share"] >= 0.90, (name, s)


def _turn_drive(g, behaviour: str, seed: int = 0):
    """The first drive of ``seed`` onwards that shows ``behaviour``."""
    for k in range(seed, seed + 400):
        dr = drivers.drives(g, 1, seed=k, mix=(1.0, 0.0, 0.0))[0]
        if any(b.startswith(behaviour) for b in dr.behaviours) and dr.events:
            return dr
    raise AssertionError(f"no drive {behaviour}")


@pytest.mark.parametrize("behaviour", ["cut", "wide", "adjacent_lane", "wait", "short"])
def test_each_behaviour_gets_its_turn_and_nothing_else(junction, behaviour):
    dr = _turn_drive(junction, behaviour)
    table, voted, _ = label_session(junction, dr.t, dr.x, dr.y, dr.heading, np.arange(len(dr.t)), P)
    (ev,) = dr.events
    turns = voted[voted["action"] == TURN]
    assert len(voted) == len(turns) == 1, (dr.behaviours, voted)  # no lane change out of the turn
    assert abs(turns["angle_deg"].iloc[0] - ev["angle_deg"]) <= 10.0
    assert abs(turns["position_m"].iloc[0] - table["driven_m"].iloc[ev["state"]]) <= 15.0
    future = dr.t + P.horizon_s <= dr.t[-1]
    done = table[future & (table["status"] == "labelled").to_numpy()]
    assert len(done) >= 0.9 * future.sum()
    ahead = done[done["driven_m"] + done["horizon_m"] < table["driven_m"].iloc[ev["state"]] - 3.0]
    seeing = done[(done["driven_m"] + done["horizon_m"] > table["driven_m"].iloc[ev["state"]] + 3.0)]
    assert (ahead["action"] != TURN).all()
    assert (seeing[seeing["driven_m"] < table["driven_m"].iloc[ev["state"]] - 3.0]["action"] == TURN).all()
    # every label carries its confidence
    assert done["match_score"].notna().all() and done["match_margin"].notna().all()


def test_standing_still_drives_no_distance():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 10.0, 0.1)
    x = np.where(t < 3, 8 * t, 24.0) + np.where((t >= 3) & (t < 7), 0.0, 8 * np.maximum(t - 7, 0))
    x = x + rng.normal(0, 0.05, len(t))  # localisation jitter at speed 0
    y = rng.normal(0, 0.05, len(t))
    d = driven_distance(x, y, t)
    standing = (t > 3.6) & (t < 6.4)
    assert np.ptp(d[standing]) < 0.05
    assert abs(d[-1] - 48.0) < 1.5  # the moving part all counted
    assert np.ptp(driven_distance(x, y)[standing]) > 1.0  # without times the jitter would count


def test_a_straight_drive_through_the_junction_gets_no_turn_and_says_why_where_it_abstains(junction):
    for seed in range(30):
        dr = drivers.drives(junction, 1, seed=seed, mix=(0.0, 1.0, 0.0))[0]
        table, voted, _ = label_session(junction, dr.t, dr.x, dr.y, dr.heading, np.arange(len(dr.t)), P)
        assert not (voted["action"] == TURN).any(), dr.behaviours
        off = table[table["status"] == "unlabelled"]
        assert off["reason_category"].isin(list(reasons.TEXT)).all()
        assert not off["reason"].str.contains(r"\d").any()  # the figures are in reason_value
