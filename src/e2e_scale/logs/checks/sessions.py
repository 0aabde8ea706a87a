"""Checks of sessions.parquet: identity, ODD surface and map reference of every session row."""

from __future__ import annotations

import pandas as pd

from e2e_scale.logs import schema
from e2e_scale.logs.checks.defects import Defect, Rows
from e2e_scale.logs.schema import SESSIONS_FILE


def check_sessions(
    sessions: pd.DataFrame, map_ids: set[str] | None, file: str = SESSIONS_FILE
) -> list[Defect]:
    """Identity, ODD surface (a known class or ``unknown``) and map reference of every session row
    (``map_ids=None``: maps.parquet unreadable, references not checked; a null map_id: no map)."""
    out: list[Defect] = []
    sid = sessions["session_id"].astype(object).reset_index(drop=True)
    mid = sessions["map_id"].astype(object).reset_index(drop=True) if "map_id" in sessions else None
    rows = Rows(sessions, file, session_id=sid.where(sid != "", None), map_id=mid)  # '' quarantines nothing
    out += rows.defects(
        sid.duplicated(keep=False).to_numpy() & sid.notna().to_numpy(),
        "duplicate_session_id",
        lambda i: f"session_id '{sid.iat[i]}' is listed more than once",
    )
    text = sid.fillna("").astype(str)
    out += rows.defects(
        sid.isna().to_numpy()
        | (text.str.len() == 0).to_numpy()
        | text.str.contains("/", regex=False).to_numpy(),
        "bad_session_id",
        lambda i: f"session_id {sid.iat[i]!r} is empty or contains '/'",
    )
    if "road_surface" in sessions:
        surf = sessions["road_surface"].astype(object).reset_index(drop=True)
        out += rows.defects(
            ~surf.isin(schema.ROAD_SURFACE_VALUES).to_numpy(),
            "unknown_road_surface",
            lambda i: f"road_surface {surf.iat[i]!r} is not one of {list(schema.ROAD_SURFACE_VALUES)}",
        )
    if mid is not None and map_ids is not None:
        # a null map_id is a session without a map (allowed); a named map must be in maps.parquet
        out += rows.defects(
            ~mid.isin(list(map_ids)).to_numpy() & mid.notna().to_numpy(),
            "unknown_map",
            lambda i: f"map_id {mid.iat[i]!r} is not in maps.parquet",
        )
    return out
