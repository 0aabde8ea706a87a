"""The ODD classes of the study, shared by the synthetic world and real logs, and how daylight is derived.

Road type and road surface are stored in the logs; the daylight class is not: it follows from each state's
UTC time and position through the solar elevation, the same way for generated and for recorded drives.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import suncalc

ROAD_TYPES = ("motorway", "urban", "residential", "rural")
DAYLIGHT_CLASSES = ("day", "night", "twilight")
ROAD_SURFACES = ("dry", "wet", "snow")
TWILIGHT_LOWER_DEG = -6.0  # civil twilight: the sun between -6 deg and the horizon [deg]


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


def state_daylight(sessions: pd.DataFrame, ego: pd.DataFrame) -> np.ndarray:
    """Solar elevation class of every ego state, from its UTC time and position."""
    start = ego["session_id"].map(sessions.set_index("session_id")["start_time_utc"])
    times = start.dt.tz_convert("UTC").dt.tz_localize(None).to_numpy().astype("datetime64[us]") + (
        ego["timestamp_s"].to_numpy() * 1e6
    ).astype("timedelta64[us]")
    return daylight_class(solar_elevation_deg(times, ego["lat"].to_numpy(), ego["lon"].to_numpy()))
