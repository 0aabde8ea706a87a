"""Issue #14 §2: the labeler on topology real maps have: lanes without lateral links, oncoming neighbours,
turn-only pockets (reached by a lane change or a split), junction lanes with a single successor, road
bends, map crops, short sessions, sessions without a map; and the real Lanelet2 map's junctions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from e2e_scale.labeling import lanelet2, quality, topology
from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.geometry import driven_distance
from e2e_scale.labeling.graph import build_lane_graph, lane_graph_from_vector_map
from e2e_scale.labeling.params import LANE_KEEP, LEFT, TURN, LabelParams
from e2e_scale.labeling.run import NO_MAP, NO_MAP_REASON, label_map, states_to_label

P = LabelParams()
OSM = "data/lanelet2/mapping_example.osm"
TURN_DEG = 77.0  # the left turn through a single-successor lane


def _lane(lane_id: str, center: np.ndarray, half_width: float = 1.75, **links) -> dict:
    d = np.gradient(center, axis=0)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    return {
        "id": lane_id,
        "center": center,
        "left": center + half_width * n,
        "right": center - half_width * n,
        **{k: set(links.get(k, ())) for k in ("next", "prev", "left_adj", "right_adj")},
    }


def _line(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    n = int(np.hypot(x1 - x0, y1 - y0)) + 1
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


def _left_arc(x0: float, y0: float, radius: float, deg: float) -> np.ndarray:
    """A lane leaving (x0, y0) eastwards and turning ``deg`` to the left on a circle."""
    a = np.linspace(0, np.radians(deg), int(radius * np.radians(deg)) + 2)
    return np.column_stack([x0 + radius * np.sin(a), y0 + radius * (1 - np.cos(a))])


def _out(arc: np.ndarray, length: float = 80.0) -> np.ndarray:
    """The straight lane continuing where ``arc`` ends, in its final direction."""
    d = arc[-1] - arc[-2]
    d /= np.linalg.norm(d)
    return arc[-1] + np.linspace(0, length, int(length) + 1)[:, None] * d


def _drive(path: np.ndarray, speed: float = 8.0, rate: float = 10.0) -> tuple[np.ndarray, ...]:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    path, s = path[keep], s[keep]
    t = np.arange(0.0, s[-1] / speed, 1.0 / rate)
    x, y = np.interp(t * speed, s, path[:, 0]), np.interp(t * speed, s, path[:, 1])
    return t, x, y, np.arctan2(np.gradient(y), np.gradient(x))


def _concat(*pieces: np.ndarray) -> np.ndarray:
    return np.vstack([pieces[0], *(p[1:] for p in pieces[1:])])


def _blend(a: np.ndarray, b: np.ndarray, x0: float, x1: float) -> np.ndarray:
    """The ego moving from lane ``a``'s line to ``b``'s (both along x) between x0 and x1."""
    w = np.clip((a[:, 0] - x0) / (x1 - x0), 0, 1)[:, None]
    w = w * w * (3 - 2 * w)
    yb = np.interp(a[:, 0], b[:, 0], b[:, 1])
    return np.column_stack([a[:, 0], (1 - w[:, 0]) * a[:, 1] + w[:, 0] * yb])


# ------------------------------------------------------------------------------ imputed lateral links


def _motorway(link: bool = False, half_width: float = 1.75, offset: float = 3.5) -> list[dict]:
    right = _lane("r", _line(0, 0, 300, 0), half_width, left_adj={"l"} if link else ())
    left = _lane("l", _line(0, offset, 300, offset), half_width, right_adj={"r"} if link else ())
    return [right, left]


def test_side_by_side_lanes_without_links_get_imputed_lateral_links_and_the_lane_change_is_labelled():
    g = build_lane_graph(_motorway())
    assert g.left[g.index["r"]] == g.index["l"] and g.right[g.index["l"]] == g.index["r"]
    assert g.imputed_lateral == 2
    assert build_lane_graph(_motorway(link=True)).imputed_lateral == 0  # the map's own links are kept
    path = _blend(_line(0, 0, 300, 0), _line(0, 3.5, 300, 3.5), 120, 160)
    t, x, y, h = _drive(path, speed=20.0)
    frames = np.arange(0, len(t), 5)
    table, voted, _ = label_session(g, t, x, y, h, frames, P)
    assert voted["action"].tolist() == [LEFT] and abs(voted["position_m"].iloc[0] - 140.0) < 1.0
    assert (table["status"] == "labelled").sum() >= len(frames) - 8  # all but the last 3 s
    # without the imputation the map cannot explain the move: never a lane change label
    _, bare, _ = label_session(build_lane_graph(_motorway(), impute=False), t, x, y, h, frames, P)
    assert LEFT not in bare["action"].tolist()


def test_no_link_is_imputed_between_lanes_apart_oncoming_or_linked_longitudinally():
    assert build_lane_graph(_motorway(half_width=1.2)).imputed_lateral == 0  # a 1.1 m gap between edges
    assert build_lane_graph(_motorway(offset=7.0)).imputed_lateral == 0  # two lane widths apart
    lanes = _motorway()
    lanes[1]["center"] = lanes[1]["center"][::-1]  # oncoming traffic beside the lane
    lanes[1]["left"], lanes[1]["right"] = lanes[1]["right"][::-1], lanes[1]["left"][::-1]
    assert build_lane_graph(lanes).imputed_lateral == 0
    lanes = _motorway(link=True)
    lanes[1]["center"] = lanes[1]["center"][::-1]  # a map linking oncoming lanes: dropped, not imputed
    g = build_lane_graph(lanes)
    assert g.dropped_oncoming == 2 and g.left[0] is None and g.imputed_lateral == 0


# -------------------------------------------------------------------------------- junction topology


def _pocket_by_lane_change() -> list[dict]:
    """A through lane t (continuing straight as ts) and, from x = 50, a left-turn-only pocket p beside it
    that the map does not link to t; p's single successor c turns 77 deg left into o."""
    c = _left_arc(100, 3.5, 20.0, TURN_DEG)
    return [
        _lane("t", _line(0, 0, 100, 0), next={"ts"}),
        _lane("ts", _line(100, 0, 200, 0)),
        _lane("p", _line(50, 3.5, 100, 3.5), next={"c"}),
        _lane("c", c, next={"o"}),
        _lane("o", _out(c)),
    ]


def _turn_labels(g, path: np.ndarray, at_m: float, angle: float) -> pd.DataFrame:
    """Label a drive; assert one voted turn of ``angle`` at ``at_m``; the frame table."""
    t, x, y, h = _drive(path)
    table, voted, _ = label_session(g, t, x, y, h, np.arange(0, len(t), 2), P)
    turns = voted[voted["action"] == TURN]
    assert len(turns) == 1, voted
    assert abs(turns["angle_deg"].iloc[0] - angle) < 3.0
    assert abs(turns["position_m"].iloc[0] - at_m) < 2.0
    done = table[table["status"] == "labelled"]
    ahead = done[(done["driven_m"] < at_m - 1) & (done["driven_m"] + done["horizon_m"] > at_m + 1)]
    assert len(ahead) and (ahead["action"] == TURN).all()
    assert np.allclose(ahead["action_distance_m"], at_m - ahead["driven_m"], atol=2.0)
    assert (ahead["action_angle_deg"] - angle).abs().max() < 3.0
    return table


def test_a_turn_pocket_reached_by_a_lane_change_is_a_turn_with_its_angle_and_distance():
    g = build_lane_graph(_pocket_by_lane_change())
    c = g.index["c"]
    assert topology.turn_class(g, g.index["p"], c, P.min_turn_deg, P.tangent_m) == topology.POCKET
    t_line = _line(0, 0, 100, 0)
    approach = _blend(t_line, _line(50, 3.5, 100, 3.5), 60, 85)
    path = _concat(approach, g.centers[c], g.centers[g.index["o"]])
    angle = topology.turn_angle(g, c, P.tangent_m)
    assert abs(angle - TURN_DEG) < 4  # end tangents over 1 m of a 1 m polyline
    table = _turn_labels(g, path, 100.0 + 0.0, angle)
    assert LEFT in set(table["action"])  # the lateral move into the pocket, on an imputed link


def test_a_turn_pocket_reached_by_a_split_is_a_turn():
    c = _left_arc(150, 3.5, 20.0, TURN_DEG)
    split = np.column_stack(
        [np.linspace(50, 150, 101), np.interp(np.linspace(50, 150, 101), [50, 80], [0, 3.5])]
    )
    lanes = [
        _lane("r", _line(0, 0, 50, 0), next={"t", "p"}),
        _lane("t", _line(50, 0, 150, 0), next={"ts"}),
        _lane("ts", _line(150, 0, 250, 0)),
        _lane("p", split, next={"c"}),
        _lane("c", c, next={"o"}),
        _lane("o", _out(c)),
    ]
    g = build_lane_graph(lanes)
    assert topology.turn_class(g, g.index["p"], g.index["c"], P.min_turn_deg, P.tangent_m) == topology.POCKET
    path = _concat(g.centers[g.index["r"]], split, g.centers[g.index["c"]], g.centers[g.index["o"]])
    at = float(driven_distance(*_concat(g.centers[g.index["r"]], split).T)[-1])
    _turn_labels(g, path, at, topology.turn_angle(g, g.index["c"], P.tangent_m))


def _single_successor_turn(crossing: bool, cut: bool = False) -> list[dict]:
    """Lane a's single successor j turns 77 deg left into o; with ``crossing`` a lane x crosses j (a
    junction), without it j is a bend of the road; ``cut``: a crop dropped a lane merging into j."""
    j = _left_arc(50, 0, 20.0, TURN_DEG)
    lanes = [
        _lane("a", _line(0, 0, 50, 0), next={"j"}),
        _lane("j", j, next={"o"}, prev={"ghost"} if cut else ()),
        _lane("o", _out(j)),
    ]
    if crossing:
        lanes.append(_lane("x", _line(62, -30, 62, 40)))
    return lanes


def test_a_junction_lane_with_a_single_successor_turning_77_deg_is_a_turn():
    g = build_lane_graph(_single_successor_turn(crossing=True))
    j = g.index["j"]
    assert len(g.successors[g.index["a"]]) == 1  # the old rule (a turn only at a fork) saw lane keeping
    assert topology.turn_class(g, g.index["a"], j, P.min_turn_deg, P.tangent_m) == topology.JUNCTION
    path = _concat(g.centers[g.index["a"]], g.centers[j], g.centers[g.index["o"]])
    table = _turn_labels(g, path, 50.0, topology.turn_angle(g, j, P.tangent_m))
    _t, x, y, h = _drive(path)
    check = quality.heading_check(table, driven_distance(x, y), h, 30.0, 45.0, 15.0)
    assert check["heading_events"] == check["events_labelled_turn"] == 1 and check["turns_small_change"] == 0


def test_a_bend_of_the_road_stays_lane_keep_and_the_heading_check_lists_it():
    g = build_lane_graph(_single_successor_turn(crossing=False))
    assert topology.turn_class(g, 0, g.index["j"], P.min_turn_deg, P.tangent_m) == topology.BEND
    path = _concat(*(g.centers[g.index[k]] for k in ("a", "j", "o")))
    t, x, y, h = _drive(path)
    table, voted, _ = label_session(g, t, x, y, h, np.arange(0, len(t), 2), P)
    assert voted.empty and (table.loc[table["status"] == "labelled", "action"] == LANE_KEEP).all()
    check = quality.heading_check(table, driven_distance(x, y), h, 30.0, 45.0, 15.0)
    assert check["events_lane_keep"] == 1 and check["states_disagreeing"] > 0


def test_where_a_map_crop_cut_the_topology_that_decides_the_states_are_unlabelled_not_lane_keep():
    g = build_lane_graph(_single_successor_turn(crossing=False, cut=True))
    assert g.dropped_references == 1 and g.index["j"] in g.cut
    assert topology.turn_class(g, 0, g.index["j"], P.min_turn_deg, P.tangent_m) == topology.UNDECIDED
    path = _concat(*(g.centers[g.index[k]] for k in ("a", "j", "o")))
    t, x, y, h = _drive(path)
    table, voted, counts = label_session(g, t, x, y, h, np.arange(0, len(t), 2), P)
    assert voted.empty and counts["undecided_turns"] == 1
    ahead = table[(table["driven_m"] < 49) & (table["driven_m"] + table["horizon_m"] > 51)]
    assert len(ahead) and (ahead["status"] == "unlabelled").all()
    assert ahead["reason"].str.startswith("turn or bend undecided").all()
    assert (ahead["reason_category"] == "turn_undecided").all()
    assert np.allclose(ahead["reason_value"].abs(), abs(topology.turn_angle(g, g.index["j"], P.tangent_m)))
    # a crop elsewhere changes nothing: the junction's crossing lane decides
    lanes = _single_successor_turn(crossing=True, cut=True)
    g2 = build_lane_graph(lanes)
    assert topology.turn_class(g2, 0, g2.index["j"], P.min_turn_deg, P.tangent_m) == topology.JUNCTION


def test_the_papers_definition_keeps_turns_at_forks_only():
    g = build_lane_graph(_single_successor_turn(crossing=True))
    path = _concat(*(g.centers[g.index[k]] for k in ("a", "j", "o")))
    t, x, y, h = _drive(path)
    paper = LabelParams(min_turn_deg=-1.0)
    _, voted, _ = label_session(g, t, x, y, h, np.arange(0, len(t), 2), paper)
    assert voted.empty


# -------------------------------------------------------------------------- states, short sessions, no map


def test_states_are_labelled_at_the_rate_and_short_sessions_say_why():
    t = np.arange(0, 10.0, 0.1)
    assert states_to_label(t, 2.0).tolist() == list(range(0, 100, 5))
    assert len(states_to_label(t, 10.0)) == 100 and len(states_to_label(t[::5], 10.0)) == 20
    g = build_lane_graph(_motorway())
    t, x, y, h = _drive(_line(0, 0, 30, 0), speed=15.0)  # 2 s of driving: shorter than the 3 s horizon
    table, _, _ = label_session(g, t, x, y, h, np.arange(len(t)), P)
    assert (table["status"] == "unlabelled").all() and table["reason"].str.contains("shorter than").all()


def test_a_session_without_a_map_is_unlabelled_no_map_for_every_state(tmp_path):
    t = np.arange(0, 20.0, 0.1)
    ego = pd.DataFrame(
        {
            "session_id": "gnss-1",
            "state_index": np.arange(len(t)),
            "timestamp_s": t,
            "x": 10.0 * t,
            "y": 0.0,
            "heading": 0.0,
            "speed_mps": 10.0,
            "map_id": None,
        }
    )
    tables, voted, _, problems, _counts, topo, checks = label_map(
        tmp_path, NO_MAP, ego, {}, P, 10.0, 2.0, None, (30.0, 45.0, 15.0)
    )
    (table,) = tables
    assert len(table) == 40 and (table["reason"] == NO_MAP_REASON).all() and not table["frame"].any()
    assert not voted and not problems and not topo and not checks


# ------------------------------------------------------------------------------------------- Lanelet2


@pytest.fixture(scope="module")
def karlsruhe(shared_dir):
    path = shared_dir / OSM
    if not path.is_file():
        pytest.skip(f"{path} is absent: the Lanelet2 tests need ../shared/{OSM}")
    return lane_graph_from_vector_map(lanelet2.vector_map(path)[0])


def test_lanelet2_junction_lane_with_a_single_successor_and_a_large_heading_change_is_a_turn(karlsruhe):
    g = karlsruhe
    cases = []
    for prev in range(len(g)):
        if len(g.successors[prev]) != 1 or len(g.predecessors[prev]) != 1:
            continue
        lane = g.successors[prev][0]
        angle = topology.turn_angle(g, lane, P.tangent_m)
        cls = topology.turn_class(g, prev, lane, P.min_turn_deg, P.tangent_m)
        if abs(angle) > 40 and cls == topology.JUNCTION and len(g.successors[lane]) == 1:
            cases.append((abs(angle), prev, lane))
    assert cases, "the Karlsruhe map has junction lanes turning > 40 deg behind a single-successor lane"
    _, prev, lane = max(cases)
    before = g.predecessors[prev][0]
    lanes = [before, prev, lane, g.successors[lane][0]]
    path = _concat(*(g.centers[i] for i in lanes))
    at = float(g.lengths[before] + g.lengths[prev])
    t, x, y, h = _drive(path, speed=6.0)
    table, voted, _ = label_session(g, t, x, y, h, np.arange(0, len(t), 2), P)
    turns = voted[voted["action"] == TURN]
    assert len(turns) == 1 and abs(turns["position_m"].iloc[0] - at) < 2.0
    assert abs(turns["angle_deg"].iloc[0] - topology.turn_angle(g, lane, P.tangent_m)) < 3.0
    first = table.iloc[0]
    if first["status"] == "labelled" and first["horizon_m"] > at:
        assert first["action"] == TURN and abs(first["action_distance_m"] - at) < 2.0


def test_lanelet2_imputation_adds_few_links_and_never_between_oncoming_lanes(karlsruhe):
    g = karlsruhe
    assert 0 < g.imputed_lateral < 0.1 * len(g)
    for i in range(len(g)):
        for j in (g.left[i], g.right[i]):
            if j is not None:
                hi, hj = g.vertex_heading[g.vertex_offset[i]], g.vertex_heading[g.vertex_offset[j]]
                assert np.cos(hi - hj) > 0  # same direction
