"""The split's per-session pass over the ego states: which sessions can enter it, and their hours, ODD
hours, H3 cells and map fixes, read in chunks of whole sessions so memory does not grow with the hours.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig


def fix_stats(ego: pd.DataFrame) -> pd.DataFrame:
    """Per session_id (first-seen order): states ``n``, ``finite`` fixes, fixes ``outside`` WGS84."""
    lat, lon = ego["lat"].to_numpy(float), ego["lon"].to_numpy(float)
    finite = np.isfinite(lat) & np.isfinite(lon)
    outside = finite & ((np.abs(lat) > 90) | (np.abs(lon) > 180))
    per = pd.DataFrame({"sid": ego["session_id"].to_numpy(), "finite": finite, "outside": outside})
    return per.groupby("sid", sort=False).agg(
        n=("finite", "size"), finite=("finite", "sum"), outside=("outside", "sum")
    )


def screen_sessions(sessions: pd.DataFrame, ego: pd.DataFrame, verdicts: pd.DataFrame) -> pd.DataFrame:
    """session_id and reason for every session that cannot enter the split (empty reason: kept)."""
    return screen_by_stats(sessions, fix_stats(ego), verdicts)


def screen_by_stats(sessions: pd.DataFrame, stats: pd.DataFrame, verdicts: pd.DataFrame) -> pd.DataFrame:
    """:func:`screen_sessions` from the per-session :func:`fix_stats` (of a table read in chunks)."""
    reasons: dict[str, list[str]] = {sid: [] for sid in sessions["session_id"]}
    quarantined = verdicts[verdicts["status"] != "ok"]
    for sid, why in zip(quarantined["session_id"], quarantined["reason"], strict=True):
        if sid in reasons:
            reasons[sid].append(f"quarantined by validate: {why}")
    for sid in reasons:
        if sid not in stats.index:
            reasons[sid].append("no ego state (no fix)")
            continue
        row = stats.loc[sid]
        if row["finite"] == 0:
            reasons[sid].append("all coordinates NaN or infinite (no valid fix)")
        elif row["outside"] > 0:
            reasons[sid].append(f"{int(row['outside'])} fix(es) outside WGS84 (|lat| > 90 or |lon| > 180)")
    orphans = sorted(set(stats.index) - set(reasons))
    table = pd.DataFrame({"session_id": list(reasons), "reason": ["; ".join(r) for r in reasons.values()]})
    if orphans:
        table = pd.concat(
            [
                table,
                pd.DataFrame(
                    {"session_id": orphans, "reason": "ego states of a session missing from sessions.parquet"}
                ),
            ],
            ignore_index=True,
        )
    return table


@dataclass
class SessionPass:
    """What the split needs of the ego states, per kept session (index = code): no per-state table."""

    hours: np.ndarray  # (sessions,) driving hours
    odd: np.ndarray  # (sessions, ODD columns) hours per category
    incidences: Any  # geo.cells.Incidences
    nan_fixes: pd.Series  # NaN fixes by code, sessions with any
    map_fixes: pd.DataFrame  # every map_stride-th finite fix (code, lat, lon), in code order


def session_pass(
    chunks: Iterable[pd.DataFrame], sessions: pd.DataFrame, code: pd.Index, stats: pd.DataFrame, s: DictConfig
) -> SessionPass:
    """Hours, ODD hours, H3 incidences and map fixes of the kept sessions, from the ego states of the kept
    sessions (``code``) in chunks of whole sessions (``odd.EGO_COLUMNS``; the split reads them with
    ``logs.io.session_chunks``): the same figures as over the whole table, at a chunk's memory."""
    from e2e_scale.geo import cells, odd

    n = len(sessions)
    hours = np.zeros(n)
    odd_h = np.zeros((n, len(odd.LAYOUT.columns)))
    nan = np.zeros(n, np.int64)
    parts, fixes = [], []
    stride = max(1, int(s.map_stride))
    # each session's first finite fix counted over the sessions in code order, for the map's sampling
    finite_n = stats["finite"].reindex(code, fill_value=0).to_numpy(np.int64)
    finite_before = np.concatenate([[0], np.cumsum(finite_n)[:-1]])
    for ego in chunks:
        ego = ego.assign(code=code.get_indexer(ego["session_id"]))
        ego = ego.sort_values(["code", "state_index"], kind="stable").reset_index(drop=True)
        sess = ego["code"].to_numpy(np.int64)
        lat, lon = ego["lat"].to_numpy(float), ego["lon"].to_numpy(float)
        finite = np.isfinite(lat) & np.isfinite(lon)
        nan += np.bincount(sess[~finite], minlength=n)
        weights = odd.state_weights(sess, ego["timestamp_s"].to_numpy(float))
        hours += np.bincount(sess, weights=weights, minlength=n) / 3600.0
        odd_h += odd.odd_hours(sess, n, odd.state_category_codes(sessions, ego), weights)
        parts.append(
            cells.session_cell_parts(
                sess[finite], lat[finite], lon[finite], int(s.resolution), float(s.max_gap_m), int(s.workers)
            )
        )
        fs = sess[finite]
        first = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
        rank = np.arange(len(fs)) - np.repeat(first, np.diff(np.r_[first, len(fs)]))
        pos = finite_before[fs] + rank  # position among all finite fixes in code order
        pick = np.flatnonzero(finite)[pos % stride == 0]
        fixes.append(
            pd.DataFrame(
                {"code": sess[pick], "lat": lat[pick], "lon": lon[pick], "pos": pos[pos % stride == 0]}
            )
        )
    map_fixes = pd.concat(fixes).sort_values("pos", kind="stable").drop(columns="pos").reset_index(drop=True)
    nan_fixes = pd.Series(nan)
    return SessionPass(hours, odd_h, cells.merge_parts(parts), nan_fixes[nan_fixes > 0], map_fixes)
