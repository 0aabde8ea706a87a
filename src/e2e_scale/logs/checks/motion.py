"""Checks of ego states that real logs get wrong: non-finite motion, an off-nominal rate, a position whose
lat/lon and x/y disagree (lat/lon swapped, x/y in another frame than the map).

They work on the arrays :func:`e2e_scale.logs.checks.ego.check_ego` has sorted by (session, state_index)
and report runs once per session (the count and row range), since a wrong frame or a NaN column spoils
every state of a session.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from e2e_scale.geo.frames import wgs84_to_local
from e2e_scale.logs.checks.defects import Defect, Rows, grouped

#: column -> check code of the motion columns that must be finite (speed has its own check, >= 0 too)
FINITE_COLUMNS = {"heading": "nan_heading", "accel_mps2": "nan_accel", "jerk_mps3": "nan_jerk"}


@dataclass(frozen=True)
class EgoLimits:
    """Tolerances of the rate and position-frame checks (the validate section's keys of the same names)."""

    nominal_rate_hz: float = 10.0  # the format's state rate [Hz]
    rate_tolerance: float = 0.05  # measured rate within this fraction of nominal [1]
    max_position_error_m: float = 5.0  # lat/lon against x/y, at the frame origin [m]
    position_error_share: float = 0.05  # more allowed per metre from the origin (a UTM grid's turn) [m/m]


def check_finite(rows: Rows, columns: Mapping[str, np.ndarray]) -> list[Defect]:
    """One defect per session and column of :data:`FINITE_COLUMNS` holding NaN or infinite values."""
    out: list[Defect] = []
    for name, values in columns.items():
        out += grouped(
            rows,
            ~np.isfinite(values),
            FINITE_COLUMNS[name],
            lambda n, lo, hi, _at, name=name: f"{n} state(s) with {name} NaN or infinite (rows {lo}..{hi})",
        )
    return out


def session_rates(codes: np.ndarray, first: np.ndarray, ts: np.ndarray, n_sessions: int) -> np.ndarray:
    """Measured state rate [Hz] per session code: 1 / the median step between consecutive finite times
    (NaN for a session with fewer than two). The median, so a dropped state or two does not move it."""
    dt = np.full(len(ts), np.nan)
    dt[1:] = ts[1:] - ts[:-1]
    with np.errstate(invalid="ignore"):
        ok = ~first & np.isfinite(dt) & (dt > 0)
    med = pd.Series(dt[ok]).groupby(codes[ok]).median()
    out = np.full(n_sessions, np.nan)
    out[med.index.to_numpy(np.int64)] = 1.0 / med.to_numpy()
    return out


def check_rate(
    rows: Rows, codes: np.ndarray, first: np.ndarray, rates: np.ndarray, limits: EgoLimits
) -> list[Defect]:
    """A defect at the first state of every session whose measured rate is off nominal."""
    start = np.flatnonzero(first)
    rate = rates[codes[start]]
    with np.errstate(invalid="ignore"):
        off = np.isfinite(rate) & (np.abs(rate / limits.nominal_rate_hz - 1.0) > limits.rate_tolerance)
    at = start[off]
    return rows.at(
        at,
        ["off_nominal_rate"] * len(at),
        [
            f"states at {r:.3g} Hz (median step {1000 / r:.0f} ms), nominal {limits.nominal_rate_hz:g} Hz "
            f"± {limits.rate_tolerance:.0%}: resample the session to {limits.nominal_rate_hz:g} Hz"
            for r in rate[off]
        ],
    )


def frame_origins(
    map_codes: np.ndarray,
    map_names: pd.Index,
    origins: Mapping[str, tuple[float, float]],
    first: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(lat0, lon0) of each state's x/y frame: its map's origin, or (no map) its session's first state.

    ``map_codes``: the state's index into ``map_names`` (-1: no map); a map without an origin gives NaN.
    """
    table = np.array([origins.get(str(m), (np.nan, np.nan)) for m in map_names], dtype=float).reshape(-1, 2)
    idx = np.arange(len(first))
    session_first = np.maximum.accumulate(np.where(first, idx, 0))
    has_map = map_codes >= 0
    safe = np.where(has_map, map_codes, 0)
    lat0 = np.where(has_map, table[safe, 0] if len(table) else np.nan, lat[session_first])
    lon0 = np.where(has_map, table[safe, 1] if len(table) else np.nan, lon[session_first])
    return lat0, lon0


def check_frame(
    rows: Rows,
    lat: np.ndarray,
    lon: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    lat0: np.ndarray,
    lon0: np.ndarray,
    limits: EgoLimits,
) -> list[Defect]:
    """x/y where lat/lon put them on the tangent plane of the frame origin (the map's, or the session's
    first state), within ``max_position_error_m + position_error_share x distance to the origin``.

    The share covers a metric map frame that is not the tangent plane (UTM turns by its grid convergence,
    a few degrees at most); a swapped lat/lon or x/y from another origin misses by far more.
    """
    with np.errstate(invalid="ignore"):
        ok = (
            np.isfinite(lat)
            & np.isfinite(lon)
            & np.isfinite(x)
            & np.isfinite(y)
            & np.isfinite(lat0)
            & np.isfinite(lon0)
            & (np.abs(lat) <= 90)
            & (np.abs(lon) <= 180)
        )
    xe = np.full(len(x), np.nan)
    ye = np.full(len(x), np.nan)
    xe[ok], ye[ok] = wgs84_to_local(lat[ok], lon[ok], lat0[ok], lon0[ok])
    err = np.hypot(x - xe, y - ye)
    allowed = limits.max_position_error_m + limits.position_error_share * np.hypot(xe, ye)
    with np.errstate(invalid="ignore"):
        bad = ok & (err > allowed)
    return grouped(
        rows,
        bad,
        "latlon_xy_mismatch",
        lambda n, lo, hi, at: (
            f"{n} state(s) whose lat/lon lie up to {err[at].max():.0f} m from their "
            f"x/y on the frame's tangent plane (rows {lo}..{hi}; tolerance {limits.max_position_error_m:g} m "
            f"+ {limits.position_error_share:g} x distance to the origin): lat/lon swapped, or x/y in "
            "another frame than the map origin (map-less: the session's first state)"
        ),
    )
