"""Checks of ego_states.parquet: per-session order, time, position, plausible motion and ODD road type.

Vectorised over NumPy arrays sorted by (session, state_index), because real folders hold millions of states.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.geo.frames import haversine_m
from e2e_scale.logs import schema
from e2e_scale.logs.checks.defects import Defect, Rows, defect, fmt, strings
from e2e_scale.logs.checks.motion import (
    FINITE_COLUMNS,
    EgoLimits,
    check_finite,
    check_frame,
    check_rate,
    frame_origins,
    session_rates,
)
from e2e_scale.logs.schema import EGO_STATES_FILE, SESSIONS_FILE


def _grouped(rows: Rows, mask: np.ndarray, keys: dict[str, pd.Series]) -> Any:
    """The rows under ``mask`` (original order) grouped by (file, *keys), with their rows in ``r``."""
    frame = pd.DataFrame(
        {"f": pd.Series(rows.file[mask], dtype=object), "r": rows.row[mask]}
        | {k: v[mask].astype(object).fillna("<null>").to_numpy() for k, v in keys.items()}
    )
    return frame.groupby(["f", *keys], sort=True)


def _in_range(rows: Rows, name: str, values: np.ndarray, bound: float) -> tuple[np.ndarray, list[Defect]]:
    """Where a coordinate (lat, lon) is finite and within [-bound, bound], and a defect where it is not."""
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(values) & (values >= -bound) & (values <= bound)
    return ok, rows.defects(
        ~ok, f"{name}_out_of_range", lambda i: f"{name} {fmt(values[i])} is not in [{-bound:g}, {bound:g}]"
    )


@dataclass
class EgoCheck:
    """What the ego-state checks found: defects, and each session's measured state rate [Hz]."""

    defects: list[Defect]
    rates: dict[str, float] = field(default_factory=dict)


def check_ego_states(
    ego: pd.DataFrame,
    session_ids: Iterable[str],
    map_ids: set[str] | None,
    max_speed_mps: float,
    max_jump_slack_m: float,
    limits: EgoLimits | None = None,
    origins: Mapping[str, tuple[float, float]] | None = None,
) -> list[Defect]:
    """The defects of :func:`check_ego` (the per-session rates left out)."""
    return check_ego(ego, session_ids, map_ids, max_speed_mps, max_jump_slack_m, limits, origins).defects


def check_ego(
    ego: pd.DataFrame,
    session_ids: Iterable[str],
    map_ids: set[str] | None,
    max_speed_mps: float,
    max_jump_slack_m: float,
    limits: EgoLimits | None = None,
    origins: Mapping[str, tuple[float, float]] | None = None,
) -> EgoCheck:
    """Per-session checks of the 10 Hz states: order, time, rate, position and its frame, finite and
    plausible motion, ODD road type.

    ``ego`` may carry ``_file``/``_row`` (see :func:`read_with_provenance`); missing optional columns skip
    their checks (the structure check reports them). States are ordered by ``state_index`` within each
    session before anything consecutive is compared, so the file's row order does not matter.
    ``origins``: map_id -> (origin_lat, origin_lon) of maps.parquet (None: the frame check only for
    map-less states, whose frame is the tangent plane at their session's first state).
    """
    limits = limits or EgoLimits()
    out: list[Defect] = []
    known = pd.Index(pd.unique(pd.Series(list(session_ids), dtype=object)))
    sid = ego["session_id"]
    codes, uniques = pd.factorize(sid, use_na_sentinel=True)
    present = pd.Index(pd.Series(uniques, dtype=object))
    for s in known.difference(present, sort=False):
        out.append(
            defect(SESSIONS_FILE, "empty_session", f"session '{s}' has no rows in ego_states", session_id=s)
        )
    if ego.empty:
        return EgoCheck(out)

    # Rows of sessions the folder does not list: one defect per (file, session), naming the rows; the
    # per-state checks below skip them (they belong to no session that could be quarantined).
    unknown = ~sid.isin(known).to_numpy()
    keep = np.flatnonzero(~unknown)
    has_index = "state_index" in ego
    state_index = ego["state_index"].to_numpy(dtype=np.float64, na_value=np.nan) if has_index else None
    if has_index:
        order = keep[np.lexsort((state_index[keep], codes[keep]))]
    else:
        order = keep[np.argsort(codes[keep], kind="stable")]
    rows = Rows(ego, EGO_STATES_FILE, ego["session_id"], ego.get("map_id"), order)
    if unknown.any():
        for (f, s), g in _grouped(rows, unknown, {"s": sid}):
            out.append(
                defect(
                    str(f),
                    "unknown_session",
                    f"{len(g)} ego state(s) of session {s!r}, which sessions.parquet does not list "
                    f"(rows {g['r'].min()}..{g['r'].max()})",
                    row=int(g["r"].min()),
                    session_id=None if s == "<null>" else s,
                )
            )
    n = len(order)
    if n == 0:
        return EgoCheck(out)
    codes = codes[order]
    first = np.ones(n, dtype=bool)
    first[1:] = codes[1:] != codes[:-1]
    cont = ~first  # this row continues the session of the previous row

    def col(name: str) -> np.ndarray | None:
        if name not in ego:
            return None
        return ego[name].to_numpy(dtype=np.float64, na_value=np.nan)[order]

    if has_index:
        si = state_index[order]
        prev = np.roll(si, 1)
        mask = (first & (si != 0)) | (cont & (si != prev + 1))
        out += rows.defects(
            mask,
            "bad_state_index",
            lambda i: (
                f"state_index {fmt(si[i])} at the start of the session (expected 0)"
                if first[i]
                else f"state_index {fmt(si[i])} follows {fmt(prev[i])} (expected {fmt(prev[i] + 1)})"
            ),
        )

    ts = col("timestamp_s")
    t_prev = None
    if ts is not None:
        nan_t = ~np.isfinite(ts)
        out += rows.defects(nan_t, "nan_timestamp", lambda i: f"timestamp_s is {fmt(ts[i])}")
        # compare with the last finite timestamp of the same session, so a NaN cannot hide a step back
        last = np.maximum.accumulate(np.where(~nan_t | first, np.arange(n), 0))
        t_prev = np.full(n, np.nan)
        t_prev[1:] = ts[last][:-1]
        t_prev[first] = np.nan
        with np.errstate(invalid="ignore"):
            back = cont & ~nan_t & np.isfinite(t_prev) & (ts <= t_prev)
        out += rows.defects(
            back,
            "non_monotonic_timestamp",
            lambda i: f"timestamp_s {fmt(ts[i])} is not after the previous {fmt(t_prev[i])}",
        )
        rates_by_code = session_rates(codes, first, ts, len(uniques))
        out += check_rate(rows, codes, first, rates_by_code, limits)
        rates = {str(uniques[c]): float(r) for c, r in enumerate(rates_by_code) if str(uniques[c]) in known}
    else:
        rates = {}

    lat, lon = col("lat"), col("lon")
    lat_ok = lon_ok = None
    if lat is not None:
        lat_ok, found = _in_range(rows, "lat", lat, 90.0)
        out += found
    if lon is not None:
        lon_ok, found = _in_range(rows, "lon", lon, 180.0)
        out += found

    x, y = col("x"), col("y")
    if x is not None and y is not None:
        bad_xy = ~(np.isfinite(x) & np.isfinite(y))
        out += rows.defects(bad_xy, "nan_xy", lambda i: f"x={fmt(x[i])}, y={fmt(y[i])}")

    if x is not None and y is not None and lat is not None and lon is not None:
        if "map_id" in ego:
            map_codes, map_names = pd.factorize(ego["map_id"], use_na_sentinel=True)
            map_codes = map_codes[order]
        else:
            map_codes, map_names = np.full(n, -1), pd.Index([])
        lat0, lon0 = frame_origins(map_codes, pd.Index(map_names), origins or {}, first, lat, lon)
        out += check_frame(rows, lat, lon, x, y, lat0, lon0, limits)

    out += check_finite(rows, {c: v for c in FINITE_COLUMNS if (v := col(c)) is not None})

    speed = col("speed_mps")
    if speed is not None:
        with np.errstate(invalid="ignore"):
            bad_v = ~(np.isfinite(speed) & (speed >= 0.0))
        out += rows.defects(
            bad_v,
            "bad_speed",
            lambda i: f"speed_mps {fmt(speed[i])} is NaN or negative",
        )

    if t_prev is not None:
        dt = np.clip(ts - t_prev, 0.0, None)
        limit = max_speed_mps * dt + max_jump_slack_m
        if x is not None and y is not None:
            dist = np.hypot(x - np.roll(x, 1), y - np.roll(y, 1))
            with np.errstate(invalid="ignore"):
                jump = cont & np.isfinite(dist) & np.isfinite(limit) & (dist > limit)
            out += rows.defects(
                jump,
                "jump_xy",
                lambda i: (
                    f"moved {dist[i]:.1f} m in {dt[i]:.3g} s from the previous state (limit {limit[i]:.1f} m)"
                ),
            )
        if lat_ok is not None and lon_ok is not None:
            ok = lat_ok & lon_ok
            pair = cont & ok & np.roll(ok, 1)
            dist = np.full(n, np.nan)
            dist[pair] = haversine_m(np.roll(lat, 1)[pair], np.roll(lon, 1)[pair], lat[pair], lon[pair])
            with np.errstate(invalid="ignore"):
                jump = pair & np.isfinite(limit) & (dist > limit)
            out += rows.defects(
                jump,
                "jump_latlon",
                lambda i: (
                    f"moved {dist[i]:.1f} m (haversine) in {dt[i]:.3g} s from the previous state "
                    f"(limit {limit[i]:.1f} m)"
                ),
            )

    if "road_type" in ego:
        road_type = ego["road_type"]
        bad_rt = ~road_type.isin(schema.ROAD_TYPE_VALUES).to_numpy()[order]
        allowed = list(schema.ROAD_TYPE_VALUES)
        at = np.flatnonzero(bad_rt)
        values = dict(zip(at.tolist(), strings(road_type, order[at]), strict=True))
        out += rows.defects(
            bad_rt, "unknown_road_type", lambda i: f"road_type {values[i]!r} is not one of {allowed}"
        )

    if rows.map_id is not None and map_ids is not None:
        # a null map_id is a map-less state (allowed); a named map must be listed
        bad_m = ~rows.map_id.isin(list(map_ids)).to_numpy() & rows.map_id.notna().to_numpy() & ~unknown
        if bad_m.any():
            for (f, s, m), g in _grouped(rows, bad_m, {"s": sid, "m": rows.map_id}):
                out.append(
                    defect(
                        str(f),
                        "unknown_map",
                        f"{len(g)} ego state(s) refer to map_id {m!r}, which maps.parquet does not list "
                        f"(rows {g['r'].min()}..{g['r'].max()})",
                        row=int(g["r"].min()),
                        session_id=s,
                        map_id=None if m == "<null>" else m,
                    )
                )
    return EgoCheck(out, rates)
