"""Trajectories at any rate to the log format's 10 Hz ego states: resampling, heading, speed and derivatives.

Every importer ends in :func:`resample_track`: real data comes at 1 Hz (phone GNSS), 5 Hz, 10 Hz (most
driving datasets) or 20 Hz and a few times with gaps or repeated fixes, and the log format wants states at
the nominal 10 Hz with speed, acceleration and jerk. Positions are interpolated with a shape-preserving
cubic (PCHIP), so a 1 Hz trace gives a continuous velocity instead of a speed that jumps at every fix.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from e2e_scale.geo.frames import wgs84_to_local

NOMINAL_RATE_HZ = 10.0
#: below this speed [m/s] a heading derived from motion is noise: the last reliable heading is held
STANDSTILL_MPS = 0.3
#: above this speed [m/s] a state counts as driving in an import's ``hours_moving``: slower is a parked or
#: queueing vehicle, or a still receiver's position jitter
MOVING_MPS = 0.5


@dataclass(frozen=True)
class Track:
    """A session's states at 10 Hz, the columns of ego_states.parquet without ids and ODD."""

    timestamp_s: np.ndarray  # s since the first state
    x: np.ndarray  # m, map frame (or the session's own tangent plane)
    y: np.ndarray
    heading: np.ndarray  # rad, counter-clockwise from +x
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    jerk_mps3: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamp_s)


def clean_times(t: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices of fixes in time order with repeated or non-finite times removed, and how many were dropped."""
    t = np.asarray(t, dtype=float)
    finite = np.flatnonzero(np.isfinite(t))
    order = finite[np.argsort(t[finite], kind="stable")]
    keep = np.concatenate([[True], np.diff(t[order]) > 0]) if len(order) else np.zeros(0, bool)
    return order[keep], int(len(t) - keep.sum())


def split_at_gaps(t: np.ndarray, max_gap_s: float) -> list[slice]:
    """Runs of increasing times without a gap longer than ``max_gap_s``: a dropout starts a new session,
    because interpolating across a tunnel or a parked car invents a drive."""
    if len(t) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    bounds = [0, *cuts.tolist(), len(t)]
    return [slice(a, b) for a, b in itertools.pairwise(bounds)]


def _interp(t: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    from scipy.interpolate import PchipInterpolator

    if len(t) < 3:
        if values.ndim == 2:
            return np.column_stack([np.interp(grid, t, v) for v in values.T])
        return np.interp(grid, t, values)
    return PchipInterpolator(t, values, axis=0)(grid)


def _motion_heading(vx: np.ndarray, vy: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Heading of the velocity; at standstill the nearest moving state's heading (0 if it never moves)."""
    heading = np.arctan2(vy, vx)
    moving = speed > STANDSTILL_MPS
    if not moving.any():
        return np.zeros_like(heading)
    idx = np.where(moving, np.arange(len(heading)), -1)
    idx = np.maximum.accumulate(idx)  # last moving state so far
    first = int(np.flatnonzero(moving)[0])
    idx[idx < 0] = first  # before the first movement: its heading
    return heading[idx]


def on_chords(
    rel_t: np.ndarray, x: np.ndarray, y: np.ndarray, grid: np.ndarray, beyond_m: float
) -> np.ndarray:
    """Which grid times fall between two fixes more than ``beyond_m`` apart (a low-rate trace's steps)."""
    far = np.hypot(np.diff(x), np.diff(y)) > beyond_m
    if len(far) == 0 or not far.any():
        return np.zeros(len(grid), dtype=bool)
    seg = np.clip(np.searchsorted(rel_t, grid, side="right") - 1, 0, len(far) - 1)
    return far[seg]


def resample_track(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    rate_hz: float = NOMINAL_RATE_HZ,
    chord_beyond_m: float | None = None,
) -> Track:
    """States at ``rate_hz`` from fixes at times ``t`` (s, increasing) and metric positions.

    ``heading`` (rad) and ``speed`` (m/s), where the source has them, are interpolated (the heading
    unwrapped); otherwise they come from the interpolated motion. Times start at 0 at the first fix; the
    last state is the last grid time not after the last fix. Between two fixes more than
    ``chord_beyond_m`` apart the positions are interpolated on the straight line (a chord, constant speed):
    a curve through fixes a block apart would be a road the source never showed.
    """
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        raise ValueError("a track needs at least two fixes")
    t0 = t[0]
    rel = t - t0
    n = int(np.floor(rel[-1] * rate_hz + 1e-6)) + 1
    grid = np.arange(n) / rate_hz
    # x and y in one interpolator (PCHIP treats columns independently: the same values as two calls)
    x, y = np.asarray(x, float), np.asarray(y, float)
    gx, gy = (np.array(c) for c in _interp(rel, np.column_stack([x, y]), grid).T)
    if chord_beyond_m is not None and n > 1:
        chord = on_chords(rel, x, y, grid, chord_beyond_m)
        gx[chord], gy[chord] = np.interp(grid[chord], rel, x), np.interp(grid[chord], rel, y)
    dt = 1.0 / rate_hz
    vx = np.gradient(gx, dt) if n > 1 else np.zeros(n)
    vy = np.gradient(gy, dt) if n > 1 else np.zeros(n)
    motion_speed = np.hypot(vx, vy)
    if speed is not None and np.isfinite(speed).all():
        gs = np.clip(np.interp(grid, rel, np.asarray(speed, float)), 0.0, None)
    else:
        gs = motion_speed
    if heading is not None and np.isfinite(heading).all():
        gh = np.interp(grid, rel, np.unwrap(np.asarray(heading, float)))
        gh = (gh + np.pi) % (2 * np.pi) - np.pi
    else:
        gh = _motion_heading(vx, vy, motion_speed)
    accel = np.gradient(gs, dt) if n > 1 else np.zeros(n)
    jerk = np.gradient(accel, dt) if n > 1 else np.zeros(n)
    return Track(grid, gx, gy, gh, gs, accel, jerk)


def geodetic_track(
    t: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    heading_deg_north: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    rate_hz: float = NOMINAL_RATE_HZ,
    chord_beyond_m: float | None = None,
) -> tuple[Track, np.ndarray, np.ndarray]:
    """A WGS84 trace as a track in the tangent plane at its first fix (the contract's frame of a session
    without a map), with the states' lat/lon. ``heading_deg_north`` is a compass course (deg clockwise from
    north), as GNSS receivers report it."""
    from e2e_scale.geo.frames import local_to_wgs84

    lat0, lon0 = float(lat[0]), float(lon[0])
    x, y = wgs84_to_local(np.asarray(lat, float), np.asarray(lon, float), lat0, lon0)
    heading = None if heading_deg_north is None else np.radians(90.0 - np.asarray(heading_deg_north, float))
    track = resample_track(t, x, y, heading, speed, rate_hz, chord_beyond_m)
    glat, glon = local_to_wgs84(track.x, track.y, lat0, lon0)
    return track, np.asarray(glat), np.asarray(glon)


def distance_m(track: Track) -> float:
    """Distance driven along the states [m]."""
    return float(np.hypot(np.diff(track.x), np.diff(track.y)).sum())
