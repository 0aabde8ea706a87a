"""Trajectories at any rate to the log format's 10 Hz ego states: resampling, heading, speed and derivatives.

Every importer ends in :func:`resample_track`: real data comes at 1 Hz (phone GNSS), 5 Hz, 10 Hz (most
driving datasets) or 20 Hz and a few times with gaps or repeated fixes, and the log format wants states at
the nominal 10 Hz with speed, acceleration and jerk. Positions are interpolated with a shape-preserving
cubic (PCHIP), so a 1 Hz trace gives a continuous velocity instead of a speed that jumps at every fix.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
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
    if len(t) and np.isfinite(t[[0, -1]]).all() and (np.diff(t) > 0).all():  # in order, all finite
        return np.arange(len(t)), 0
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


def on_chords(
    rel_t: np.ndarray, x: np.ndarray, y: np.ndarray, grid: np.ndarray, beyond_m: float
) -> np.ndarray:
    """Which grid times fall between two fixes more than ``beyond_m`` apart (a low-rate trace's steps)."""
    far = np.hypot(np.diff(x), np.diff(y)) > beyond_m
    if len(far) == 0 or not far.any():
        return np.zeros(len(grid), dtype=bool)
    seg = np.clip(np.searchsorted(rel_t, grid, side="right") - 1, 0, len(far) - 1)
    return far[seg]


#: states computed beyond each end of a chunk: speed, acceleration and jerk are central differences of
#: one another (three states each side), so a chunk's own states come out as they do in one pass
_MARGIN_STATES = 4
#: fixes beyond each end of a chunk's states: a PCHIP's slope at a fix depends on its two neighbours
_MARGIN_FIXES = 2


def resample_chunks(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    rate_hz: float = NOMINAL_RATE_HZ,
    chord_beyond_m: float | None = None,
    chunk_states: int | None = None,
) -> Iterator[Track]:
    """:func:`resample_track`'s states, ``chunk_states`` at a time (all at once with None), equal to the
    one pass whatever the chunk: each chunk is computed over a few states and fixes more than it keeps
    (PCHIP and central differences are local), and the held standstill heading is carried over.
    Memory holds the fixes and one chunk, not the track."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        raise ValueError("a track needs at least two fixes")
    rel = t - t[0]
    n = int(np.floor(rel[-1] * rate_hz + 1e-6)) + 1
    x, y = np.asarray(x, float), np.asarray(y, float)
    step = n if chunk_states is None else max(1, int(chunk_states))
    dt = 1.0 / rate_hz
    given_speed = np.asarray(speed, float) if speed is not None and np.isfinite(speed).all() else None
    given_heading = (
        np.unwrap(np.asarray(heading, float)) if heading is not None and np.isfinite(heading).all() else None
    )

    def motion(i0: int, i1: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(first state computed, grid, x, y, vx, vy) over states i0..i1 and their margins."""
        e0, e1 = max(0, i0 - _MARGIN_STATES), min(n, i1 + _MARGIN_STATES)
        grid = np.arange(e0, e1) / rate_hz
        if e0 == 0 and e1 == n:
            fixes = slice(0, len(rel))
        else:
            first = int(np.searchsorted(rel, grid[0], side="right")) - 1
            last = int(np.searchsorted(rel, grid[-1], side="right")) - 1
            fixes = slice(max(0, first - _MARGIN_FIXES), min(len(rel), last + 2 + _MARGIN_FIXES))
        r, fx, fy = rel[fixes], x[fixes], y[fixes]
        # x and y in one interpolator (PCHIP treats columns independently: the same values as two calls)
        gx, gy = (np.array(c) for c in _interp(r, np.column_stack([fx, fy]), grid).T)
        if chord_beyond_m is not None and n > 1:
            chord = on_chords(r, fx, fy, grid, chord_beyond_m)
            gx[chord], gy[chord] = np.interp(grid[chord], r, fx), np.interp(grid[chord], r, fy)
        vx = np.gradient(gx, dt) if n > 1 else np.zeros(len(grid))
        vy = np.gradient(gy, dt) if n > 1 else np.zeros(len(grid))
        return e0, grid, gx, gy, vx, vy

    held = 0.0  # the heading of the last moving state so far (motion headings only)
    first_chunk = None  # computed once for the first movement's heading, kept for the pass below
    if given_heading is None:  # before the first movement a track holds that movement's heading
        for i0 in range(0, n, step):
            computed = motion(i0, min(n, i0 + step))
            if i0 == 0:
                first_chunk = computed
            e0, _grid, _gx, _gy, vx, vy = computed
            keep = slice(i0 - e0, min(n, i0 + step) - e0)
            moving = np.flatnonzero(np.hypot(vx[keep], vy[keep]) > STANDSTILL_MPS)
            if len(moving):
                held = float(np.arctan2(vy[keep][moving[0]], vx[keep][moving[0]]))
                break
    for i0 in range(0, n, step):
        i1 = min(n, i0 + step)
        e0, grid, gx, gy, vx, vy = first_chunk if i0 == 0 and first_chunk else motion(i0, i1)
        if given_speed is not None:
            gs = np.clip(np.interp(grid, rel, given_speed), 0.0, None)
        else:
            gs = np.hypot(vx, vy)
        accel = np.gradient(gs, dt) if n > 1 else np.zeros(len(grid))
        jerk = np.gradient(accel, dt) if n > 1 else np.zeros(len(grid))
        keep = slice(i0 - e0, i1 - e0)
        if given_heading is not None:
            gh = np.interp(grid[keep], rel, given_heading)
            gh = (gh + np.pi) % (2 * np.pi) - np.pi
        else:
            gh, held = _held_heading(vx[keep], vy[keep], held)
        yield Track(grid[keep], gx[keep], gy[keep], gh, gs[keep], accel[keep], jerk[keep])


def _held_heading(vx: np.ndarray, vy: np.ndarray, held: float) -> tuple[np.ndarray, float]:
    """Heading of the velocity; at standstill the last moving state's (``held`` before the chunk's first
    movement); and the heading held after the chunk."""
    heading = np.arctan2(vy, vx)
    moving = np.hypot(vx, vy) > STANDSTILL_MPS
    idx = np.maximum.accumulate(np.where(moving, np.arange(len(heading)), -1))  # last moving state so far
    out = np.where(idx >= 0, heading[np.maximum(idx, 0)], held)
    return out, float(out[-1]) if len(out) else held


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
    (track,) = resample_chunks(t, x, y, heading, speed, rate_hz, chord_beyond_m)
    return track


def state_count(t: np.ndarray, rate_hz: float = NOMINAL_RATE_HZ) -> int:
    """How many states :func:`resample_track` makes of fixes at times ``t`` (s, increasing)."""
    return int(np.floor((float(t[-1]) - float(t[0])) * rate_hz + 1e-6)) + 1


def geodetic_chunks(
    t: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    heading_deg_north: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    rate_hz: float = NOMINAL_RATE_HZ,
    chord_beyond_m: float | None = None,
    chunk_states: int | None = None,
) -> Iterator[tuple[Track, np.ndarray, np.ndarray]]:
    """A WGS84 trace as a track in the tangent plane at its first fix (the contract's frame of a session
    without a map), with the states' lat/lon, ``chunk_states`` states at a time (:func:`resample_chunks`).
    ``heading_deg_north`` is a compass course (deg clockwise from north), as GNSS receivers report it."""
    from e2e_scale.geo.frames import local_to_wgs84

    lat0, lon0 = float(lat[0]), float(lon[0])
    x, y = wgs84_to_local(np.asarray(lat, float), np.asarray(lon, float), lat0, lon0)
    heading = None if heading_deg_north is None else np.radians(90.0 - np.asarray(heading_deg_north, float))
    for track in resample_chunks(t, x, y, heading, speed, rate_hz, chord_beyond_m, chunk_states):
        glat, glon = local_to_wgs84(track.x, track.y, lat0, lon0)
        yield track, np.asarray(glat), np.asarray(glon)


def geodetic_track(
    t: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    heading_deg_north: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    rate_hz: float = NOMINAL_RATE_HZ,
    chord_beyond_m: float | None = None,
) -> tuple[Track, np.ndarray, np.ndarray]:
    """:func:`geodetic_chunks` in one pass: the whole track and its states' lat/lon."""
    (one,) = geodetic_chunks(t, lat, lon, heading_deg_north, speed, rate_hz, chord_beyond_m)
    return one


def distance_m(track: Track) -> float:
    """Distance driven along the states [m]."""
    return float(np.hypot(np.diff(track.x), np.diff(track.y)).sum())
