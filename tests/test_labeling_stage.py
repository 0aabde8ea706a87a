"""Issue #14: the label stage on a pose-only log (no frames tables) with a real map and a map-less GNSS
session (log contract v2): ego states labelled at the configured rate, `no map` counted, the quality and
topology tables written; and the lane-graph cache returns the graph it was given."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely
from hydra import compose, initialize_config_dir

from e2e_scale.cli import main
from e2e_scale.config import CONFIG_DIR
from e2e_scale.labeling import lanelet2, topology
from e2e_scale.labeling.geometry import driven_distance
from e2e_scale.labeling.graph import lane_graph_from_vector_map
from e2e_scale.labeling.io import load_labels
from e2e_scale.labeling.maps import read_lane_graph
from e2e_scale.labeling.params import TURN, LabelParams
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.store import BuildResult, publish

OSM = "data/lanelet2/mapping_example.osm"
MAP_ID = "lanelet2:karlsruhe"
P = LabelParams()


def _junction_route(g) -> tuple[np.ndarray, float]:
    """A drive through the map's sharpest junction lane behind a single-successor lane; where it turns."""
    best = None
    for prev in range(len(g)):
        if len(g.successors[prev]) != 1 or len(g.predecessors[prev]) != 1:
            continue
        lane = g.successors[prev][0]
        angle = abs(topology.turn_angle(g, lane, P.tangent_m))
        junction = topology.turn_class(g, prev, lane, P.min_turn_deg, P.tangent_m) == topology.JUNCTION
        if angle > 40 and junction and g.successors[lane] and (best is None or angle > best[0]):
            best = (angle, prev, lane)
    assert best is not None
    _, prev, lane = best
    lanes = [prev, lane]
    while len(lanes) < 6 and g.predecessors[lanes[0]] and g.predecessors[lanes[0]][0] not in lanes:
        lanes.insert(0, g.predecessors[lanes[0]][0])  # some way before the junction
    while len(lanes) < 8 and g.successors[lanes[-1]] and g.successors[lanes[-1]][0] not in lanes:
        lanes.append(g.successors[lanes[-1]][0])
    path = np.vstack([g.centers[lanes[0]], *(g.centers[i][1:] for i in lanes[1:])])
    return path, float(sum(g.lengths[i] for i in lanes[: lanes.index(lane)]))


def _ego(sid: str, path: np.ndarray, map_id: str | None, speed: float = 6.0) -> pd.DataFrame:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    t = np.arange(0.0, s[-1] / speed, 0.1)
    x, y = np.interp(t * speed, s, path[:, 0]), np.interp(t * speed, s, path[:, 1])
    return pd.DataFrame(
        {
            "session_id": sid,
            "state_index": np.arange(len(t), dtype=np.int64),
            "timestamp_s": t,
            "x": x,
            "y": y,
            "heading": np.arctan2(np.gradient(y), np.gradient(x)),
            "speed_mps": speed,
            "map_id": map_id,
        }
    )


@pytest.fixture(scope="module")
def pose_only_log(shared_dir, tmp_path_factory) -> tuple[Path, float]:
    """A log folder with ego states and one map only: a drive through a Karlsruhe junction and a GNSS
    trace without a map (null map_id)."""
    path = shared_dir / OSM
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    logs = tmp_path_factory.mktemp("pose-only")
    vec_map, _ = lanelet2.vector_map(path, MAP_ID)
    io.save_vector_map(vec_map, io.map_file(logs, MAP_ID))
    g = lane_graph_from_vector_map(vec_map)
    route, at = _junction_route(g)
    gnss = np.column_stack([np.linspace(0, 400, 401), 20 * np.sin(np.linspace(0, 3, 401))])
    ego = pd.concat([_ego("karlsruhe-1", route, MAP_ID), _ego("gnss-1", gnss, None, 12.0)], ignore_index=True)
    ego.to_parquet(logs / "ego_states.parquet", index=False)
    return logs, at


def test_label_stage_on_a_pose_only_log_with_a_map_less_session(pose_only_log, tmp_path):
    logs, at = pose_only_log
    common = ["profile=test", f"paths.root={tmp_path}", f"source={logs}", "label.state_rate_hz=5"]
    registry.forget()
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("label", overrides=common)

    def verdicts(tmp: Path) -> BuildResult:  # validate's artifact, as the contract v2 validator writes it
        pd.DataFrame({"session_id": ["karlsruhe-1", "gnss-1"], "status": "ok", "reason": ""}).to_parquet(
            tmp / "sessions.parquet", index=False
        )
        return BuildResult(summary={"source": str(logs), "usable": True})

    publish(registry.artifact_for("validate", cfg), "", verdicts)
    try:
        assert main(["label", *common]) == 0
        out = registry.artifact_for("label", cfg).path
    finally:
        registry.forget()
    labels = load_labels(out)
    ego = pd.read_parquet(logs / "ego_states.parquet")
    per_session = labels.groupby("session_id").size()
    for sid, e in ego.groupby("session_id"):  # 5 Hz of a 10 Hz log: every second state
        assert per_session[sid] == (len(e) + 1) // 2
    assert not labels["frame"].any()
    gnss = labels[labels["session_id"] == "gnss-1"]
    assert (gnss["status"] == "unlabelled").all() and (gnss["reason"] == "no map").all()
    drive = labels[(labels["session_id"] == "karlsruhe-1") & (labels["status"] == "labelled")]
    e = ego[ego["session_id"] == "karlsruhe-1"]
    driven = driven_distance(e["x"].to_numpy(), e["y"].to_numpy())[drive["state_index"].to_numpy()]
    mask = (driven < at - 1) & (driven + 18.0 > at + 1)  # 3 s at 6 m/s: the turn within the horizon
    turns = drive[mask]
    assert len(turns) >= 3 and (turns["action"] == TURN).all()
    assert np.allclose(turns["action_distance_m"].to_numpy(), at - driven[mask], atol=2.0)
    summary = json.loads((out / "manifest.json").read_text())["summary"]
    assert summary["sessions_without_map"] == 1 and summary["states_without_map"] == len(gnss)
    assert summary["frames"] == 0 and summary["states"] == len(labels)
    assert summary["voted_actions"][TURN] >= 1
    # the confidence of every label and the reasons as categories, grouped in the report's yield
    assert drive["match_score"].notna().all() and drive["match_margin"].notna().all()
    assert (gnss["reason_category"] == "no_map").all() and gnss["reason_value"].isna().all()
    assert summary["unlabelled_categories"]["no_map"] == len(gnss)
    report = (out / "report.md").read_text()
    assert "## Yield" in report and "| no_map | no map |" in report
    topo = pd.read_parquet(out / "map_topology.parquet")
    assert topo["map_id"].tolist() == [MAP_ID] and topo["imputed_lateral"].iloc[0] > 0
    heading = pd.read_parquet(out / "heading_check.parquet")
    assert heading["session_id"].tolist() == ["karlsruhe-1"] and heading["events_labelled_turn"].iloc[0] >= 1
    report = (out / "report.md").read_text()
    assert "1 session(s) without a map" in report and "## Map topology" in report
    assert (tmp_path / "cache" / "lane_graphs").is_dir()  # the lane graph, cached by the map's hash


def test_the_lane_graph_cache_returns_the_graph_it_was_given(pose_only_log, tmp_path):
    logs, _ = pose_only_log
    path = io.map_file(logs, MAP_ID)
    built = read_lane_graph(path, tmp_path)
    (entry,) = tmp_path.glob("*.pkl")
    cached = read_lane_graph(path, tmp_path)
    assert cached is not built and cached.ids == built.ids and cached.left == built.left
    assert np.array_equal(cached.tree.data, built.tree.data)
    x, y = built.centers[0][:, 0] + 0.1, built.centers[0][:, 1]
    inside = shapely.contains_xy(built.polygon_array[0], x, y)
    assert inside.any() and np.array_equal(shapely.contains_xy(cached.polygon_array[0], x, y), inside)
    entry.write_bytes(b"not a pickle")  # a damaged entry is rebuilt, not trusted
    assert read_lane_graph(path, tmp_path).ids == built.ids


def test_a_cache_entry_others_could_write_is_never_unpickled(pose_only_log, tmp_path, monkeypatch):
    import pickle

    logs, _ = pose_only_log
    path = io.map_file(logs, MAP_ID)
    built = read_lane_graph(path, tmp_path)
    (entry,) = tmp_path.glob("*.pkl")
    loads = []
    monkeypatch.setattr(pickle, "load", lambda f: loads.append(f) or built)
    entry.chmod(0o666)  # group/world-writable: somebody else may have put a payload there
    assert read_lane_graph(path, tmp_path).ids == built.ids and not loads
    entry.chmod(0o600)
    read_lane_graph(path, tmp_path)
    assert len(loads) == 1
