"""Coordinate frames shared by the synthetic world and real logs: WGS84 <-> a local map frame, distances.

One Earth radius for everything that turns degrees into metres (the world's map frames, validate's jump
check, H3 gap filling, the Lanelet2 importer), so that a position converted one way and back agrees.
"""

from __future__ import annotations

import numpy as np

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG) [m]


def local_to_wgs84(x: np.ndarray, y: np.ndarray, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """Map frame (x east, y north, metres) to lat/lon on a local tangent plane at (lat0, lon0)."""
    lat = lat0 + np.degrees(np.asarray(y) / EARTH_RADIUS_M)
    lon = lon0 + np.degrees(np.asarray(x) / (EARTH_RADIUS_M * np.cos(np.radians(lat0))))
    return lat, lon


def wgs84_to_local(
    lat: np.ndarray, lon: np.ndarray, lat0: float, lon0: float
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`local_to_wgs84`."""
    y = np.radians(np.asarray(lat) - lat0) * EARTH_RADIUS_M
    x = np.radians(np.asarray(lon) - lon0) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    return x, y


def haversine_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Great-circle distance [m] between WGS84 positions: exact at any distance, for real logs' fixes."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dlat, dlon = p2 - p1, np.radians(lon2 - lon1)
    a = np.sin(dlat / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dlon / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))
