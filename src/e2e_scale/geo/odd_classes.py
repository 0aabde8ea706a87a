"""The ODD classes of the study, shared by the synthetic world and real logs, and how daylight is derived.

Road type and road surface are stored in the logs; the daylight class is not: it follows from each state's
UTC time and position through the solar elevation, the same way for generated and for recorded drives.
Real logs may not know a class (an anonymised start time, a road type the source does not give): they say
``unknown``, which every stage carries as such and never replaces by an invented class.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import suncalc

ROAD_TYPES = ("motorway", "urban", "residential", "rural")
DAYLIGHT_CLASSES = ("day", "night", "twilight")
ROAD_SURFACES = ("dry", "wet", "snow")
#: the value a log gives an ODD field it does not know (road_type, road_surface; daylight without a time)
UNKNOWN = "unknown"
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
    """'day' (sun above the horizon), 'twilight' (-6..0 deg), 'night' (below -6 deg); NaN: 'unknown'."""
    elevation = np.asarray(elevation_deg, dtype=float)
    known = np.where(elevation > 0.0, "day", np.where(elevation > TWILIGHT_LOWER_DEG, "twilight", "night"))
    return np.where(np.isfinite(elevation), known, UNKNOWN)


def state_daylight(sessions: pd.DataFrame, ego: pd.DataFrame) -> np.ndarray:
    """Solar elevation class of every ego state, from its UTC time and position.

    A session whose ``start_time_utc`` is null (anonymised) gets ``unknown``: suncalc would read the
    missing time as some instant and invent a class.
    """
    start = pd.to_datetime(
        ego["session_id"].map(sessions.set_index("session_id")["start_time_utc"]), utc=True
    )
    times = start.dt.tz_localize(None).to_numpy().astype("datetime64[us]") + (
        np.nan_to_num(ego["timestamp_s"].to_numpy(float)) * 1e6
    ).astype("timedelta64[us]")
    elevation = solar_elevation_deg(times, ego["lat"].to_numpy(), ego["lon"].to_numpy())
    known_time = ~np.isnat(times) & np.isfinite(ego["timestamp_s"].to_numpy(float))
    return daylight_class(np.where(known_time, elevation, np.nan))
