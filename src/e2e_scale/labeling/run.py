"""Labelling the sessions of one map: which ego states get labels, the lane graph, every session's table.

The label stage's work unit, kept here so it is a pure function of its inputs (a log folder, a map id, the
map's ego states, the frame states, parameters). ``label`` labels ego states at ``state_rate_hz`` (every
10 Hz state by default, the paper's data), not only camera frames: a pose-only log still gets its actions and
statistics, and every frame row takes its state's label (the frame's state is always among those labelled).
A session without a map (null ``map_id``, the log contract v2) is ``unlabelled`` with reason ``no map``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.labeling import quality, reasons
from e2e_scale.labeling.actions import label_session
from e2e_scale.labeling.geometry import driven_distance
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.maps import read_lane_graph
from e2e_scale.labeling.params import ACTIONS, LANE_KEEP, TURN, LabelParams

NO_MAP = ""  # the map key of sessions without a map
NO_MAP_REASON = reasons.text(reasons.NO_MAP)


def states_to_label(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Positions of the states at ``rate_hz`` from the session's first state (the first state at or after
    each tick; every state where the log's own rate is lower)."""
    if not len(t):
        return np.zeros(0, np.int64)
    ticks = np.arange(0.0, t[-1] - t[0] + 1e-9, 1.0 / rate_hz) + t[0]
    return np.unique(np.searchsorted(t, ticks - 1e-6).clip(0, len(t) - 1)).astype(np.int64)


def new_counts() -> dict:
    return {
        "snapshots": 0,
        "unmatched_snapshots": 0,
        "undecided_turns": 0,
        "heading_rejected_turns": 0,
        "voted_any_fork": dict.fromkeys(ACTIONS[1:], 0),
    }


def add_counts(total: dict, part: dict) -> None:
    """Add a session's (or a task's) counts into ``total`` (numbers, and dicts of numbers by key)."""
    for k, v in total.items():
        if isinstance(v, dict):
            for a in v:
                v[a] += part[k].get(a, 0)
        else:
            total[k] = v + part.get(k, 0)


def unlabelled(
    sid: str,
    states: np.ndarray,
    reason: str,
    frame: np.ndarray | bool = True,
    category: str = "",
) -> pd.DataFrame:
    """Rows of states that get no label, with the reason (its category: ``category``, else the one whose
    text ``reason`` is, else :data:`reasons.QUARANTINED` for validate's verdicts)."""
    if not category:
        category = next((c for c, (text, _unit) in reasons.TEXT.items() if text == reason), "")
    return pd.DataFrame(
        {
            "session_id": sid,
            "state_index": np.asarray(states, dtype=np.int64),
            "status": "unlabelled",
            "reason": reason,
            "reason_category": category or reasons.MAP_UNREADABLE,
            "reason_value": np.nan,
            "action": LANE_KEEP,
            "action_distance_m": np.nan,
            "action_angle_deg": np.nan,
            "lane_sequence_id": "",
            "match_score": np.nan,
            "match_margin": np.nan,
            "action_any_fork": LANE_KEEP,
            "frame": frame,
        }
    )


def map_topology(map_id: str, graph: LaneGraph | None) -> dict:
    """What the labeler did to a map's topology: imputed lateral links, dropped references."""
    if graph is None:
        return {"map_id": map_id, "lanes": 0, "imputed_lateral": 0, "dropped_references": 0, "oncoming": 0}
    return {
        "map_id": map_id,
        "lanes": len(graph),
        "imputed_lateral": graph.imputed_lateral,
        "dropped_references": graph.dropped_references,
        "oncoming": graph.dropped_oncoming,
    }


def label_map(
    source: Path,
    map_id: str,
    ego: pd.DataFrame,
    frames: dict[str, np.ndarray],
    p: LabelParams,
    tolerance_deg: float,
    rate_hz: float,
    cache_dir: Path | None,
    heading_check: tuple[float, float, float],  # window [m], large and small heading changes [deg]
) -> tuple[list[pd.DataFrame], list[pd.DataFrame], list[pd.DataFrame], list[dict], dict, dict, list[dict]]:
    """Label every session of one map: (state tables, voted actions, turn quality, map problems, counts,
    the map's topology row, the heading-check rows per session)."""
    from e2e_scale.logs import io

    graph: LaneGraph | None = None
    problem = ""
    if map_id == NO_MAP:
        problem = NO_MAP_REASON
    else:
        path = io.map_file(source, map_id)
        if not path.is_file():
            problem = f"map file {path} is missing"
        else:
            try:
                graph = read_lane_graph(path, cache_dir)
            except Exception as err:  # a corrupt protobuf: the map's states are unlabelled, the rest go on
                problem = f"map file {path} cannot be read ({type(err).__name__}: {err})"
            if graph is not None and len(graph) == 0:
                problem = f"map {map_id} has no lanes"
    problems = [{"map_id": map_id, "lane_id": "", "problem": problem}] if problem and map_id != NO_MAP else []
    if graph is not None:
        problems += [{"map_id": map_id, **pr} for pr in graph.problems]
    tables, voted_all, turn_q, checks = [], [], [], []
    counts = new_counts()
    for sid, e in ego.groupby("session_id", sort=False):
        e = e.sort_values("state_index", kind="stable")
        states = e["state_index"].to_numpy(np.int64)
        t = e["timestamp_s"].to_numpy(float)
        want = frames.get(sid, np.zeros(0, np.int64))
        pos = np.searchsorted(states, want)
        found = (pos < len(states)) & (states[np.minimum(pos, len(states) - 1)] == want)
        rows = np.union1d(states_to_label(t, rate_hz), pos[found])
        is_frame = np.isin(rows, pos[found])
        if problem == NO_MAP_REASON:
            table = unlabelled(sid, states[rows], NO_MAP_REASON, is_frame)
            table["speed_mps"] = e["speed_mps"].to_numpy(float)[rows]
        else:
            x, y = e["x"].to_numpy(float), e["y"].to_numpy(float)
            heading = e["heading"].to_numpy(float)
            table, voted, c = label_session(graph, t, x, y, heading, rows, p, problem)
            add_counts(counts, c)
            table["session_id"] = sid
            table["state_index"] = states[rows]
            table["speed_mps"] = e["speed_mps"].to_numpy(float)[rows]
            table["frame"] = is_frame
            check = quality.heading_check(table, driven_distance(x, y, t), heading, *heading_check)
            checks.append({"session_id": sid, **check})
        if (~found).any():
            table = pd.concat(
                [table, unlabelled(sid, want[~found], "frame has no ego state")], ignore_index=True
            )
        tables.append(table)
        if problem == NO_MAP_REASON:
            continue
        if len(voted) and graph is not None:
            q = quality.turn_alignment(graph, voted[voted["action"] == TURN], tolerance_deg)
            q.insert(0, "session_id", sid)
            turn_q.append(q)
            voted = voted.assign(
                session_id=sid,
                from_lane=[graph.ids[i] for i in voted["from_lane"]],
                lane=[graph.ids[i] for i in voted["lane"]],
                after=[graph.ids[i] if i >= 0 else "" for i in voted["after"]],
            )
            voted_all.append(voted)
    topo = map_topology(map_id, graph) if map_id != NO_MAP else {}
    return tables, voted_all, turn_q, problems, counts, topo, checks
