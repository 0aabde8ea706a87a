"""Operational design domain tags that are computed, not stored: the solar elevation class."""

from __future__ import annotations

import numpy as np
import suncalc

TWILIGHT_LOWER_DEG = -6.0  # civil twilight: the sun between -6 deg and the horizon


def solar_elevation_deg(
    times_utc: np.ndarray, lat: np.ndarray | float, lon: np.ndarray | float
) -> np.ndarray:
    """Sun elevation above the horizon [deg] at UTC times and WGS84 positions (vectorised, suncalc).

    suncalc reads integer datetimes as nanoseconds, so times are converted to datetime64[ns] first.
    """
    times = np.asarray(times_utc).astype("datetime64[ns]")
    altitude = suncalc.get_position(times, np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))[
        "altitude"
    ]
    return np.degrees(np.asarray(altitude, dtype=float))


def daylight_class(elevation_deg: np.ndarray) -> np.ndarray:
    """'day' (sun above the horizon), 'twilight' (-6..0 deg) or 'night' (below -6 deg)."""
    elevation = np.asarray(elevation_deg, dtype=float)
    return np.where(elevation > 0.0, "day", np.where(elevation > TWILIGHT_LOWER_DEG, "twilight", "night"))
