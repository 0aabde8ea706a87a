"""Headline figures of a log folder: hours, counts, the realised ODD mix and action mix."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd

from e2e_scale.geo.odd_classes import DAYLIGHT_CLASSES, ROAD_SURFACES, ROAD_TYPES, state_daylight

ACTION_HORIZON_S = 3.0  # an action counts for a state when it starts within this much future [s]


def time_shares(values: np.ndarray, categories: list[str]) -> dict[str, float]:
    """Share of states (= of driving time at a fixed rate) per category."""
    counts = pd.Series(values).value_counts()
    total = max(1, int(counts.sum()))
    return {c: round(float(counts.get(c, 0)) / total, 4) for c in categories}


def action_shares(ego: pd.DataFrame, maneuvers: pd.DataFrame, rate_hz: float) -> dict[str, float]:
    """Share of states whose next action (a fork turn or a lane change) starts within the horizon."""
    n = len(ego)
    kind = np.full(n, "lane_keep", dtype=object)
    if len(maneuvers):
        offsets = pd.Series(np.arange(n), index=ego.index).groupby(ego["session_id"]).min()
        horizon = round(ACTION_HORIZON_S * rate_hz)
        m = maneuvers[maneuvers.get("at_fork", True) | maneuvers["kind"].str.startswith("lane_change")]
        base = m["session_id"].map(offsets).to_numpy()
        for start, k in zip(base + m["start_state"].to_numpy(), m["kind"].to_numpy(), strict=True):
            kind[max(0, start - horizon) : start + 1] = "turn" if k.startswith("turn") else "lane_change"
    return time_shares(kind, ["lane_keep", "turn", "lane_change"])


def world_summary(
    sessions: pd.DataFrame, ego: pd.DataFrame, frames: pd.DataFrame, maneuvers: pd.DataFrame, rate_hz: float
) -> dict:
    surface_by_state = ego["session_id"].map(sessions.set_index("session_id")["road_surface"]).to_numpy()
    return {
        "hours": round(float(sessions["duration_s"].sum()) / 3600.0, 3),
        "distance_km": round(float(sessions["distance_m"].sum()) / 1000.0, 1),
        "sessions": len(sessions),
        "ego_states": len(ego),
        "frames": len(frames),
        "regions": int(sessions["region"].nunique()),
        "countries": int(sessions["country"].nunique()),
        "road_type_mix": time_shares(ego["road_type"].to_numpy(), list(ROAD_TYPES)),
        "daylight_mix": time_shares(state_daylight(sessions, ego), list(DAYLIGHT_CLASSES)),
        "surface_mix": time_shares(surface_by_state, list(ROAD_SURFACES)),
        "action_mix": action_shares(ego, maneuvers, rate_hz),
    }


def world_summary_chunked(
    sessions: pd.DataFrame,
    ego_chunks: Iterable[pd.DataFrame],
    n_frames: int,
    maneuvers: pd.DataFrame,
    rate_hz: float,
) -> dict:
    """:func:`world_summary` from ego states in chunks of whole sessions (in table order), so a world of
    any size is summarised at a chunk's memory plus two bytes per state (the action kind and one
    comparison with it)."""
    from collections import Counter

    road: Counter = Counter()
    daylight: Counter = Counter()
    surface: Counter = Counter()
    first: dict[str, int] = {}
    n = 0
    surface_of = sessions.set_index("session_id")["road_surface"]
    for ego in ego_chunks:
        road.update(pd.Series(ego["road_type"].to_numpy()).value_counts().to_dict())
        daylight.update(pd.Series(state_daylight(sessions, ego)).value_counts().to_dict())
        surface.update(pd.Series(ego["session_id"].map(surface_of).to_numpy()).value_counts().to_dict())
        pos = pd.Series(np.arange(n, n + len(ego)), index=ego["session_id"].to_numpy())
        for sid, p in pos.groupby(level=0, sort=False).min().items():
            first.setdefault(sid, int(p))
        n += len(ego)
    kinds = ("lane_keep", "turn", "lane_change")
    kind = np.zeros(n, dtype=np.int8)
    if len(maneuvers):
        horizon = round(ACTION_HORIZON_S * rate_hz)
        m = maneuvers[maneuvers.get("at_fork", True) | maneuvers["kind"].str.startswith("lane_change")]
        base = m["session_id"].map(pd.Series(first)).to_numpy()
        for start, k in zip(base + m["start_state"].to_numpy(), m["kind"].to_numpy(), strict=True):
            kind[max(0, start - horizon) : start + 1] = 1 if k.startswith("turn") else 2
    # counted kind by kind: np.bincount would widen the per-state array to 8 bytes a state first
    per_kind = [int(np.count_nonzero(kind == i)) for i in range(len(kinds))]
    actions = Counter({kinds[i]: c for i, c in enumerate(per_kind) if c})

    def shares(counts: Counter, categories: Iterable[str]) -> dict[str, float]:
        total = max(1, int(sum(counts.values())))
        return {c: round(float(counts.get(c, 0)) / total, 4) for c in categories}

    return {
        "hours": round(float(sessions["duration_s"].sum()) / 3600.0, 3),
        "distance_km": round(float(sessions["distance_m"].sum()) / 1000.0, 1),
        "sessions": len(sessions),
        "ego_states": n,
        "frames": n_frames,
        "regions": int(sessions["region"].nunique()),
        "countries": int(sessions["country"].nunique()),
        "road_type_mix": shares(road, ROAD_TYPES),
        "daylight_mix": shares(daylight, DAYLIGHT_CLASSES),
        "surface_mix": shares(surface, ROAD_SURFACES),
        "action_mix": shares(actions, kinds),
    }
