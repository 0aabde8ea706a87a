"""Issue #4: action labeling — lane graph, anchor paths, actions, bad input, accuracy, Lanelet2, the stage."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely

from e2e_scale.cli import main
from e2e_scale.labeling import accuracy, dmap, lanelet2, segments
from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.graph import build_lane_graph, lane_graph_from_vector_map
from e2e_scale.labeling.io import LABEL_COLUMNS, load_labels
from e2e_scale.labeling.params import LANE_KEEP, LEFT, RIGHT, TURN, LabelParams
from e2e_scale.logs import io

P = LabelParams()
OSM = "data/lanelet2/mapping_example.osm"


def _straight(lane_id: str, y: float, x0: float = 0.0, x1: float = 200.0, **links) -> dict:
    xs = np.linspace(x0, x1, int(x1 - x0) + 1)
    center = np.column_stack([xs, np.full_like(xs, y)])
    return {
        "id": lane_id,
        "center": center,
        "left": center + np.array([0, 1.75]),
        "right": center - np.array([0, 1.75]),
        "next": set(links.get("next", ())),
        "left_adj": set(links.get("left_adj", ())),
        "right_adj": set(links.get("right_adj", ())),
    }


def _drive(path: np.ndarray, speed: float = 10.0, rate: float = 10.0) -> tuple[np.ndarray, ...]:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    t = np.arange(0.0, s[-1] / speed, 1.0 / rate)
    x, y = np.interp(t * speed, s, path[:, 0]), np.interp(t * speed, s, path[:, 1])
    heading = np.arctan2(np.gradient(y), np.gradient(x))
    return t, x, y, heading


# --------------------------------------------------------------------------------------- graph and paths


def test_lane_graph_drops_oncoming_neighbours_and_counts_references_outside_the_map():
    a = _straight("a", 0.0, left_adj={"b"}, right_adj={"ghost"}, next={"missing"})
    b = _straight("b", 3.5)
    b["center"] = b["center"][::-1]  # oncoming traffic on the left
    g = build_lane_graph([a, b])
    assert g.left[0] is None and g.dropped_oncoming == 1  # never imputed back either: it runs the other way
    # a map crop's references to lanes outside it: dropped and counted, the lane marked cut, not unusable
    assert g.dropped_references == 2 and g.cut == {0} and g.cut_next == {0: 1}
    assert not g.problems and not g.bad
    assert max(np.diff(g.arcs[0])) <= 1.0 + 1e-9


def test_enumeration_covers_successors_and_lateral_moves():
    lanes = [
        _straight("a", 0.0, 0, 50, next={"c"}, left_adj={"b"}),
        _straight("b", 3.5, 0, 50, next={"d"}, right_adj={"a"}),
        _straight("c", 0.0, 50, 120),
        _straight("d", 3.5, 50, 120),
    ]
    g = build_lane_graph(lanes)
    paths = dmap.enumerate_paths(g, [(0, 0.0)], 100.0, 1, 64)
    seqs = {tuple(g.ids[i] for i in p.lanes) for p in paths}
    assert ("a", "c") in seqs and ("a", "b", "d") in seqs
    assert all(sum(k in ("left", "right") for k in p.kinds) <= 1 for p in paths)


def _two_lane_road():
    return build_lane_graph(
        [
            _straight("r", 0.0, 0, 300, left_adj={"l"}),
            _straight("l", 3.5, 0, 300, right_adj={"r"}),
        ]
    )


def test_lane_change_left_found_at_its_place_and_lane_keep_elsewhere():
    g = _two_lane_road()
    xs = np.linspace(0, 300, 601)
    w = np.clip((xs - 120) / 40, 0, 1)
    y = 3.5 * w * w * (3 - 2 * w)  # lane change centred at x = 140
    t, x, yy, h = _drive(np.column_stack([xs, y]))
    frames = np.arange(0, len(t), 5)
    table, voted, _ = label_session(g, t, x, yy, h, frames, P)
    assert voted["action"].tolist() == [LEFT]
    assert abs(voted["position_m"].iloc[0] - 140.0) < 0.2  # where the ego crosses the lane boundary
    done = table[table["status"] == "labelled"]
    expect = np.where(
        (done["driven_m"] <= 140) & (done["driven_m"] + done["horizon_m"] >= 140), LEFT, LANE_KEEP
    )
    assert (done["action"].to_numpy() == expect).all()
    sel = done["action"] == LEFT
    assert np.allclose(done.loc[sel, "action_distance_m"], 140 - done.loc[sel, "driven_m"], atol=1.0)
    # driven the other way round the same road (on the left lane drifting right): a right change
    t2, x2, y2, h2 = _drive(np.column_stack([xs, 3.5 - y]))
    _, voted2, _ = label_session(g, t2, x2, y2, h2, frames, P)
    assert voted2["action"].tolist() == [RIGHT]


def test_bad_input_is_unlabelled_with_reasons():
    g = _two_lane_road()
    t, x, y, h = _drive(np.column_stack([np.linspace(0, 300, 301), np.zeros(301)]))
    # off every lane: the ego 20 m beside the road for a stretch
    y_off = np.where((x > 100) & (x < 160), 20.0, y)
    table, _, _ = label_session(g, t, x, y_off, h, np.arange(0, len(t), 10), P)
    reasons = set(table["reason"])
    assert any(r.startswith("ego off every lane") for r in reasons)
    assert any("horizon" in r for r in reasons)
    # a few categories, each with one text; the figure in its own column
    assert {"off_map", "no_future"} <= set(table["reason_category"])
    assert table.groupby("reason_category")["reason"].nunique().max() == 1
    off = table[table["reason_category"] == "off_map"]
    assert (off["reason_value"] > 10).all() and not any(c.isdigit() for r in reasons for c in r)
    assert (table.loc[table["status"] == "unlabelled", "action"] == LANE_KEEP).all()
    # a session shorter than the horizon
    short, _, _ = label_session(g, t[:20], x[:20], y[:20], h[:20], np.array([0, 10]), P)
    assert (short["status"] == "unlabelled").all() and short["reason"].str.contains("shorter than").all()
    # a map without lanes
    empty, _, _ = label_session(build_lane_graph([]), t, x, y, h, np.array([0, 50]), P)
    assert (empty["reason"] == "map has no lanes").all()
    # a path over a lane with a degenerate centre line
    broken = build_lane_graph(
        [_straight("r", 0.0, 0, 300, next={"dot"}), {"id": "dot", "center": [[300, 0]]}]
    )
    assert broken.bad == {1} and broken.problems[0]["problem"].startswith("centre line has fewer")
    # a crop's reference outside the map does not stop the labels
    cropped = build_lane_graph([_straight("r", 0.0, 0, 300, next={"outside"})])
    ok, _, _ = label_session(cropped, t, x, y, h, np.array([0, 50]), P)
    assert (ok["status"] == "labelled").all() and (ok["action"] == LANE_KEEP).all()


# --------------------------------------------------------------------------- accuracy on the synthetic world


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("label")
    for stage in ("generate", "validate", "label"):
        assert main([stage, "profile=test", f"paths.root={root}"]) in (0, None)
    return root


@pytest.fixture(scope="module")
def labelled(world) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every 10 Hz state of the test world labelled, with its truth; and per true maneuver, the error of
    the voted action nearest it."""
    gen = next((world / "generate").glob("test-*"))
    ego_all = io.read_table(gen, "ego_states.parquet")
    man = pd.read_parquet(gen / "ground_truth" / "maneuvers.parquet")
    rows, errors = [], []
    for mid, ego in ego_all.groupby("map_id"):
        g = lane_graph_from_vector_map(io.load_vector_map(io.map_file(gen, mid)))
        for sid, e in ego.groupby("session_id"):
            e = e.sort_values("state_index").reset_index(drop=True)
            frames = np.arange(len(e))  # every 10 Hz state, as the paper's data
            cols = [e[c].to_numpy() for c in ("timestamp_s", "x", "y", "heading")]
            table, voted, _ = label_session(g, *cols, frames, P)
            truth = accuracy.true_actions(g, e, man[man["session_id"] == sid])
            forks = accuracy.expected_labels(table, truth, junction_turns=False)["true_action"]
            rows.append(
                pd.concat([table, accuracy.expected_labels(table, truth)], axis=1).assign(
                    true_fork_only=forks
                )
            )
            errors.append(accuracy.action_errors(truth, voted))
    res = pd.concat(rows, ignore_index=True)
    return res[res["status"] == "labelled"], pd.concat(errors, ignore_index=True)


def test_accuracy_against_the_generators_ground_truth(labelled):
    done, per_maneuver = labelled
    matrix = accuracy.confusion(done["true_action"], done["action"])
    print("\nconfusion matrix (rows true, columns labelled), every 10 Hz state:\n", matrix)
    near, far = done[done["near"]], done[~done["near"]]
    acc_near = (near["action"] == near["true_action"]).mean()
    acc_far = (far["action"] == far["true_action"]).mean()
    print(
        f"action-type accuracy: {acc_near:.4%} near a maneuver ({len(near)}), "
        f"{acc_far:.4%} elsewhere ({len(far)})"
    )
    # against the paper's fork-only truth the junction turns (stems of T junctions) count as lane keeping
    fork_near = (near["action"] == near["true_fork_only"]).mean()
    fork_far = (far["action"] == far["true_fork_only"]).mean()
    print(f"against the fork-only truth: {fork_near:.4%} near a maneuver, {fork_far:.4%} elsewhere")
    assert acc_near >= 0.99 and acc_far >= 0.999
    hit = done[(done["action"] == done["true_action"]) & (done["action"] != LANE_KEEP)]
    err = (hit["action_distance_m"] - hit["true_distance_m"]).abs()
    turns = hit["action"] == TURN
    assert turns.sum() > 50 and err[turns].max() <= 2.0
    assert (hit.loc[turns, "action_angle_deg"] - hit.loc[turns, "true_angle_deg"]).abs().max() <= 5.0
    # lane changes: where the driven path crosses into the new lane, within 2 m for the large majority
    lc = ~turns
    print(
        f"lane-change distance error over {lc.sum()} frames: median {err[lc].median():.2f} m, "
        f"p90 {err[lc].quantile(0.9):.2f} m, within 2 m {np.mean(err[lc] <= 2):.1%}"
    )
    assert lc.sum() > 200 and err[lc].median() <= 0.5 and err[lc].quantile(0.9) <= 2.0
    assert np.mean(err[lc] <= 2.0) >= 0.95
    # every true lane change voted, near the generator's noise-free middle too (its driver's lateral
    # noise moves the real crossing by metres: the gap is reported, loosely bounded)
    changes = per_maneuver[per_maneuver["action"] != TURN]
    assert len(changes) >= 8 and changes["error_m"].notna().all()
    assert changes["error_m"].abs().max() <= 2.0
    gap = changes["intended_error_m"].abs()
    print(f"lane changes against the noise-free middle: median {gap.median():.2f} m, max {gap.max():.2f} m")
    assert gap.median() <= 4.0


def test_reusing_the_lane_sequence_labels_as_matching_each_snapshot(world):
    """The fast path (one lane sequence per stretch) against every snapshot matched on its own."""
    gen = next((world / "generate").glob("test-*"))
    ego_all = io.read_table(gen, "ego_states.parquet")
    mid = sorted(ego_all["map_id"].unique())[0]
    g = lane_graph_from_vector_map(io.load_vector_map(io.map_file(gen, mid)))
    same, n, own = 0, 0, 0
    for _sid, e in ego_all[ego_all["map_id"] == mid].groupby("session_id"):
        e = e.sort_values("state_index")
        cols = [e[c].to_numpy() for c in ("timestamp_s", "x", "y", "heading")]
        frames = np.arange(0, len(e), 5)
        fast, v_fast, counts = label_session(g, *cols, frames, P)
        ref, v_ref, _ = label_session(g, *cols, frames, P, reuse=False)
        same += int(((fast["action"] == ref["action"]) & (fast["status"] == ref["status"])).sum())
        n += len(frames)
        own += counts["own_match_snapshots"]
        assert v_fast["action"].tolist() == v_ref["action"].tolist()
        assert np.allclose(v_fast["position_m"], v_ref["position_m"], atol=0.5)
    assert n > 500 and same / n >= 0.995
    assert own == 0  # the synthetic lanes chain everywhere


def test_strip_iou_scores_the_ego_buffer_against_the_lane_corridor():
    """A path inside its lane's corridor (1.5 m off the centre line of a 3.5 m lane) scores IoU 1; one
    0.5 m outside it scores the 1 m buffers' IoU at 0.5 m apart, shapely's polygon IoU of the ego's buffer
    and the corridor's edge buffered alike."""
    g = _two_lane_road()
    xs = np.linspace(20, 100, 81)
    paths = dmap.enumerate_paths(g, [(0, 20.0)], 80.0, 1, 64)
    inside = dmap.match(g, np.column_stack([xs, np.full_like(xs, -1.5)]), paths, 0.5)
    assert [g.ids[i] for i in inside.path.lanes] == ["r"] and inside.iou == pytest.approx(1.0)
    outside = dmap.match(g, np.column_stack([xs, np.full_like(xs, -2.25)]), paths, 0.5)
    assert [g.ids[i] for i in outside.path.lanes] == ["r"] and outside.inside == 0.0
    ego_buf = shapely.LineString(np.column_stack([xs, np.full_like(xs, -2.25)])).buffer(dmap.BUFFER_M)
    edge_buf = shapely.LineString(np.column_stack([xs, np.full_like(xs, -1.75)])).buffer(dmap.BUFFER_M)
    inter = shapely.intersection(ego_buf, edge_buf).area
    assert abs(inter / (ego_buf.area + edge_buf.area - inter) - outside.iou) < 0.03


# ------------------------------------------------------------------------ one lane sequence per stretch


def _path(g, ego: np.ndarray) -> segments.LanePath:
    e = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ego, axis=0), axis=1))])
    return segments.match_lane_path(g, ego, e, P.off_lane_m, np.radians(P.max_heading_deg), P.end_margin_m)


def _curve(lane_id: str, x0: float, radius: float, side: float, length: float, **links) -> dict:
    """A lane leaving (x0, 0) eastwards and bending left (side 1) or right (-1) on a circle."""
    s = np.linspace(0, length, int(length) + 1)
    a = s / radius
    center = np.column_stack([x0 + radius * np.sin(a), side * radius * (1 - np.cos(a))])
    normal = np.column_stack([-side * np.sin(a), np.cos(a)])  # to the lane's left
    return {
        "id": lane_id,
        "center": center,
        "left": center + 1.75 * normal,
        "right": center - 1.75 * normal,
        "next": set(links.get("next", ())),
        "left_adj": set(),
        "right_adj": set(),
    }


def test_overlapping_branches_after_a_fork_fold_into_the_one_driven():
    g = build_lane_graph(
        [
            _straight("a", 0.0, 0, 50, next={"b", "c"}),
            _straight("b", 0.0, 50, 120),
            _curve("c", 50.0, 60.0, 1.0, 60.0),
        ]
    )
    c = g.centers[g.index["c"]]
    wiggle = 0.12 * np.sin(np.arange(len(c)) * 1.7)  # noise larger than the branches' gap at first
    ego = np.vstack([g.centers[g.index["a"]][:-1], c + np.column_stack([np.zeros(len(c)), wiggle])])
    lp = _path(g, ego)
    assert [g.ids[i] for i in lp.lanes] == ["a", "c"] and lp.kinds == ["start", "next"]
    assert not lp.broken.any()


def _fork():
    return build_lane_graph(
        [
            _straight("a", 0.0, 0, 50, next={"b", "c"}),
            _straight("b", 0.0, 50, 200),
            _curve("c", 50.0, 60.0, 1.0, 90.0),  # 90 m on a 60 m radius: 86 deg to the left
        ]
    )


def test_turn_threshold_labels_the_straight_fork_branch_lane_keep_and_reports_it_as_a_turn():
    """The paper calls every fork a turn; min_turn_deg (30 deg) keeps the straight branch lane keeping.
    Both labellings come out of one run, and ``action_any_fork`` equals a run without the threshold."""
    g = _fork()
    straight = _drive(np.vstack([g.centers[g.index["a"]][:-1], g.centers[g.index["b"]]]))
    frames = np.arange(0, len(straight[0]), 5)
    table, voted, counts = label_session(g, *straight, frames, P)
    done = table[table["status"] == "labelled"]
    assert voted.empty and (done["action"] == LANE_KEEP).all()
    before = done[(done["driven_m"] <= 50) & (done["driven_m"] + done["horizon_m"] >= 50)]
    assert len(before) and (before["action_any_fork"] == TURN).all()  # the fork is inside their horizon
    assert (done.loc[~done.index.isin(before.index), "action_any_fork"] == LANE_KEEP).all()
    assert counts["voted_any_fork"] == {LEFT: 0, RIGHT: 0, TURN: 1}
    every_fork = dataclasses.replace(P, min_turn_deg=-1.0)
    ref, ref_voted, _ = label_session(g, *straight, frames, every_fork)
    assert ref["action"].tolist() == table["action_any_fork"].tolist()
    assert ref_voted["action"].tolist() == [TURN] and abs(ref_voted["angle_deg"].iloc[0]) < 1.0
    # the curved branch turns by more than the threshold: a turn either way
    curved = _drive(np.vstack([g.centers[g.index["a"]][:-1], g.centers[g.index["c"]]]))
    table, voted, _ = label_session(g, *curved, np.arange(0, len(curved[0]), 5), P)
    assert voted["action"].tolist() == [TURN] and (table["action"] == table["action_any_fork"]).all()


def test_a_branch_merging_before_a_join_folds_into_the_lane_driven():
    # m1 comes straight in, m2 joins at a shallow angle; both end where z starts
    m2 = np.column_stack([np.linspace(0, 50, 51), 4.0 * np.linspace(1.0, 0.0, 51) ** 2])
    up = np.array([0.0, 1.75])
    rec2 = {"id": "m2", "center": m2, "left": m2 + up, "right": m2 - up, "next": {"z"}}
    g = build_lane_graph([_straight("m1", 0.0, 0, 50, next={"z"}), rec2, _straight("z", 0.0, 50, 120)])
    ego = np.vstack([g.centers[g.index["m1"]][:-1] + np.array([0.0, 0.1]), g.centers[g.index["z"]]])
    lp = _path(g, ego)
    assert [g.ids[i] for i in lp.lanes] == ["m1", "z"] and not lp.broken.any()


def test_drifting_along_a_lane_boundary_is_one_lane_change():
    g = _two_lane_road()
    xs = np.linspace(0, 200, 201)
    y = np.where(xs < 100, 0.0, 3.5)
    y[95:106] = 1.75 + 0.05 * (-1.0) ** np.arange(11)  # back and forth across the boundary for 10 m
    lp = _path(g, np.column_stack([xs, y]))
    assert [g.ids[i] for i in lp.lanes] == ["r", "l"] and lp.kinds == ["start", "left"]
    t, x, yy, h = _drive(np.column_stack([xs, y]))
    _, voted, _ = label_session(g, t, x, yy, h, np.arange(0, len(t), 10), P)
    assert voted["action"].tolist() == [LEFT]


def test_a_gap_in_the_lane_graph_falls_back_to_each_snapshot_matching_on_its_own():
    # lanes a and b line up but the map links neither to the other
    g = build_lane_graph([_straight("a", 0.0, 0, 100), _straight("b", 0.0, 100, 250)])
    t, x, y, h = _drive(np.column_stack([np.linspace(0, 250, 251), np.zeros(251)]))
    lp = _path(g, np.column_stack([x, y]))
    assert lp.broken.any() and lp.kinds.count("start") == 2
    table, voted, counts = label_session(g, t, x, y, h, np.arange(0, len(t), 10), P)
    assert 0 < counts["own_match_snapshots"] < counts["snapshots"]
    assert voted.empty and (table["action"] == LANE_KEEP).all()


def test_stage_writes_the_label_contract(world):
    out = next((world / "label").glob("test-*"))
    labels = load_labels(out)
    assert list(labels.columns[: len(LABEL_COLUMNS)]) == LABEL_COLUMNS
    gen = next((world / "generate").glob("test-*"))
    frames = io.read_table(gen, "frames.parquet")[["session_id", "state_index"]].drop_duplicates()
    rows = labels[labels["frame"]]  # every frame row, and the states at label.state_rate_hz (10 Hz: all)
    assert len(rows) == len(frames)
    assert set(map(tuple, rows[["session_id", "state_index"]].to_numpy())) == set(
        map(tuple, frames.to_numpy())
    )
    assert len(labels) == len(io.read_table(gen, "ego_states.parquet"))
    done = labels[labels["status"] == "labelled"]
    assert (done["reason"] == "").all() and done["action"].isin([LANE_KEEP, LEFT, RIGHT, TURN]).all()
    assert done.loc[done["action"] == LANE_KEEP, "action_distance_m"].isna().all()
    assert (done.loc[done["action"].isin([LEFT, RIGHT]), "action_angle_deg"] == 0).all()
    summary = json.loads((out / "manifest.json").read_text())["summary"]
    assert summary["states"] == len(labels) and summary["states_labelled"] == len(done)
    assert summary["frames"] == len(rows) and summary["frames_labelled"] == int(
        (rows["status"] == "labelled").sum()
    )
    # the synthetic maps link every same-direction neighbour on roads: imputed links are the parallel
    # connectors through intersections, counted per map
    topology = pd.read_parquet(out / "map_topology.parquet")
    assert summary["imputed_lateral_links"] == topology["imputed_lateral"].sum() > 0
    heading = pd.read_parquet(out / "heading_check.parquet")
    assert len(heading) == labels["session_id"].nunique() and heading["heading_events"].sum() > 0
    assert "map-free heading-change detector" in (out / "report.md").read_text()
    # the action mix with the 30 deg turn threshold and with every fork a turn (the paper's definition)
    mix, any_fork = summary["action_mix"], summary["action_mix_any_fork"]
    assert abs(sum(any_fork.values()) - 1) < 1e-3 and any_fork[TURN] >= mix[TURN]
    assert summary["voted_actions_any_fork"][TURN] >= summary["voted_actions"][TURN]
    assert summary["voted_actions_any_fork"][LEFT] == summary["voted_actions"][LEFT]
    assert "every fork a turn" in (out / "report.md").read_text()
    for name in ("actions.parquet", "turn_alignment.parquet", "speed_distribution.png", "report.md"):
        assert (out / name).exists()


# ------------------------------------------------------------------------------------------- Lanelet2


@pytest.fixture(scope="module")
def karlsruhe(shared_dir):
    path = shared_dir / OSM
    if not path.is_file():
        pytest.skip(f"{path} is absent: the Lanelet2 tests need ../shared/{OSM}")
    vec_map, _origin = lanelet2.vector_map(path)
    return lane_graph_from_vector_map(vec_map)


def test_lanelet2_map_is_a_consistent_vector_map(karlsruhe):
    g = karlsruhe
    assert len(g) > 371  # 371 lanelets, minus non-vehicle ones, plus the reverse of two-way lanelets
    assert not g.problems
    assert sum(len(s) > 1 for s in g.successors) >= 10  # forks
    assert sum(n is not None for n in g.left) >= 20  # same-direction neighbours


def _route(g, lanes: list[int], lateral: dict[int, int] | None = None) -> np.ndarray:
    pts = [g.centers[lanes[0]]] + [g.centers[i][1:] for i in lanes[1:]]
    return np.concatenate(pts)


def test_lanelet2_turns_left_and_right_with_angles_and_distances(karlsruhe):
    g = karlsruhe
    from e2e_scale.labeling.geometry import local_turn_angle

    found = {1: None, -1: None}
    for f in range(len(g)):
        if len(g.successors[f]) < 2:
            continue
        for s in g.successors[f]:
            angle = local_turn_angle(g, s, P.tangent_m)
            side = 1 if angle > 0 else -1
            if abs(angle) > 45 and found[side] is None and g.lengths[f] > 15 and g.successors[s]:
                found[side] = (f, s, g.successors[s][0], angle)
    assert found[1] and found[-1], "the map has a left and a right turn at a fork"
    for f, s, after, angle in found.values():
        path = _route(g, [f, s, after])
        t, x, y, h = _drive(path, speed=8.0)
        table, voted, _ = label_session(g, t, x, y, h, np.array([0]), P)
        turns = voted[voted["action"] == TURN]
        assert len(turns) == 1
        assert np.sign(turns["angle_deg"].iloc[0]) == np.sign(angle)
        assert abs(turns["angle_deg"].iloc[0] - angle) < 5
        assert abs(turns["position_m"].iloc[0] - g.lengths[f]) < 2.0
        row = table.iloc[0]
        if row["horizon_m"] >= g.lengths[f]:
            assert row["action"] == TURN and abs(row["action_distance_m"] - g.lengths[f]) < 2.0


def test_lanelet2_lane_changes_both_ways(karlsruhe):
    g = karlsruhe
    seen = set()
    for a in range(len(g)):
        for side, nb in ((LEFT, g.left[a]), (RIGHT, g.right[a])):
            if nb is None or side in seen or g.lengths[a] < 40 or g.lengths[nb] < 40:
                continue
            ca, cb = g.centers[a], g.centers[nb]
            n = 200
            sa = np.linspace(0, g.lengths[a], n)
            pa = np.column_stack([np.interp(sa, g.arcs[a], ca[:, 0]), np.interp(sa, g.arcs[a], ca[:, 1])])
            sb = np.linspace(0, g.lengths[nb], n)
            pb = np.column_stack([np.interp(sb, g.arcs[nb], cb[:, 0]), np.interp(sb, g.arcs[nb], cb[:, 1])])
            u = np.clip((np.arange(n) - 0.3 * n) / (0.4 * n), 0, 1)[:, None]
            path = (1 - u * u * (3 - 2 * u)) * pa + u * u * (3 - 2 * u) * pb
            t, x, y, h = _drive(path, speed=8.0)
            _, voted, _ = label_session(g, t, x, y, h, np.array([0]), P)
            mid = np.linalg.norm(np.diff(path[: n // 2 + 1], axis=0), axis=1).sum()
            assert voted["action"].tolist() == [side], (g.ids[a], g.ids[nb])
            assert abs(voted["position_m"].iloc[0] - mid) < 2.0
            seen.add(side)
    assert seen == {LEFT, RIGHT}
