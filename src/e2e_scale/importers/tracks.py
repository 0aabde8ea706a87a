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


class Resampler:
    """:func:`resample_chunks`'s states from a run's fixes as they arrive (a trace read a chunk of rows at a
    time), ``chunk_states`` states at a time: each chunk is computed when the fixes its margins need are in,
    over the same few fixes as the one pass (PCHIP and central differences are local), so the states are
    the same bits; fixes behind the next chunk's are let go. ``n`` is the run's state count, ``held`` the
    heading before its first movement (None: found from the fixes, which must then come in one piece);
    ``heading``/``speed``: whether the fixes carry them (heading unwrapped, radians)."""

    def __init__(
        self,
        n: int,
        rate_hz: float = NOMINAL_RATE_HZ,
        chord_beyond_m: float | None = None,
        chunk_states: int | None = None,
        held: float | None = 0.0,
        heading: bool = False,
        speed: bool = False,
    ) -> None:
        self.n, self.rate, self.chord = int(n), float(rate_hz), chord_beyond_m
        self.step = self.n if chunk_states is None else max(1, int(chunk_states))
        self.dt = 1.0 / rate_hz
        self.held, self.use_heading, self.use_speed = held, heading, speed
        self.fixes = [np.empty(0) for _ in range(5)]  # rel t, x, y, heading, speed of the fixes kept
        self.base = 0  # index in the run of the first fix kept
        self.i0 = 0  # the next state to make
        self.cached: tuple | None = None  # the first chunk's motion, computed while finding ``held``

    def _add(self, *columns: np.ndarray | None) -> None:
        for k, c in enumerate(columns):
            if c is None or not len(c):
                continue
            c = np.asarray(c, float)
            self.fixes[k] = np.concatenate([self.fixes[k], c]) if len(self.fixes[k]) else c

    def motion(self, i0: int, i1: int, final: bool) -> tuple | None:
        """(first state computed, grid, x, y, vx, vy) over states i0..i1 and their margins; None while
        the fixes they need have not all come."""
        n, rel, x, y = self.n, self.fixes[0], self.fixes[1], self.fixes[2]
        e0, e1 = max(0, i0 - _MARGIN_STATES), min(n, i1 + _MARGIN_STATES)
        grid = np.arange(e0, e1) / self.rate
        if e0 == 0 and e1 == n:
            if not final:
                return None
            fixes = slice(0, len(rel))
        else:
            first = int(np.searchsorted(rel, grid[0], side="right")) - 1 + self.base
            last = int(np.searchsorted(rel, grid[-1], side="right")) - 1 + self.base
            hi = last + 2 + _MARGIN_FIXES - self.base
            if hi > len(rel) and not final:
                return None
            fixes = slice(max(0, first - _MARGIN_FIXES) - self.base, min(len(rel), hi))
        r, fx, fy = rel[fixes], x[fixes], y[fixes]
        # x and y in one interpolator (PCHIP treats columns independently: the same values as two calls)
        gx, gy = (np.array(c) for c in _interp(r, np.column_stack([fx, fy]), grid).T)
        if self.chord is not None and n > 1:
            chord = on_chords(r, fx, fy, grid, self.chord)
            gx[chord], gy[chord] = np.interp(grid[chord], r, fx), np.interp(grid[chord], r, fy)
        vx = np.gradient(gx, self.dt) if n > 1 else np.zeros(len(grid))
        vy = np.gradient(gy, self.dt) if n > 1 else np.zeros(len(grid))
        return e0, grid, gx, gy, vx, vy

    def _let_go(self, i0: int) -> None:
        """Drop the fixes no chunk from state ``i0`` on needs."""
        rel = self.fixes[0]
        if not len(rel) or i0 >= self.n:
            return
        first = int(np.searchsorted(rel, max(0, i0 - _MARGIN_STATES) / self.rate, side="right")) - 1
        cut = max(0, first + self.base - _MARGIN_FIXES) - self.base
        if cut > 0:
            self.fixes = [f[cut:] if len(f) else f for f in self.fixes]
            self.base += cut

    def find_held(
        self, rel: np.ndarray, x: np.ndarray, y: np.ndarray, final: bool = False, let_go: bool = False
    ) -> float | None:
        """Feed fixes while looking for the first movement: its heading once found (then ``held``), None
        while not yet; with ``final``, 0.0 where the run never moves. ``let_go``: drop the fixes behind
        (a probe that makes no state after)."""
        if self.held is not None:
            return self.held
        self._add(rel, x, y)
        while self.i0 < self.n:
            i1 = min(self.n, self.i0 + self.step)
            computed = self.motion(self.i0, i1, final)
            if computed is None:
                return None
            if self.i0 == 0:
                self.cached = computed
            e0, _grid, _gx, _gy, vx, vy = computed
            keep = slice(self.i0 - e0, i1 - e0)
            moving = np.flatnonzero(np.hypot(vx[keep], vy[keep]) > STANDSTILL_MPS)
            if len(moving):
                self.held = float(np.arctan2(vy[keep][moving[0]], vx[keep][moving[0]]))
                return self.held
            self.i0 = i1
            if let_go:
                self._let_go(i1)
        if final:
            self.held = 0.0
        return self.held

    def feed(
        self,
        rel: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        heading: np.ndarray | None = None,
        speed: np.ndarray | None = None,
        final: bool = False,
    ) -> Iterator[Track]:
        """The chunks of states the fixes so far allow (all that are left with ``final``)."""
        self._add(rel, x, y, heading if self.use_heading else None, speed if self.use_speed else None)
        if self.held is None:  # the fixes in one piece: the first movement's heading from them
            if not final:
                raise ValueError("a Resampler without held needs its fixes in one piece")
            if self.use_heading:
                self.held = 0.0
            else:
                self.find_held(np.empty(0), np.empty(0), np.empty(0), final=True)
                self.i0 = 0
        n, dt = self.n, self.dt
        while self.i0 < n:
            i0 = self.i0
            i1 = min(n, i0 + self.step)
            computed = self.cached if i0 == 0 and self.cached else self.motion(i0, i1, final)
            if computed is None:
                return
            self.cached = None
            e0, grid, gx, gy, vx, vy = computed
            rel_all = self.fixes[0]
            if self.use_speed:
                gs = np.clip(np.interp(grid, rel_all, self.fixes[4]), 0.0, None)
            else:
                gs = np.hypot(vx, vy)
            accel = np.gradient(gs, dt) if n > 1 else np.zeros(len(grid))
            jerk = np.gradient(accel, dt) if n > 1 else np.zeros(len(grid))
            keep = slice(i0 - e0, i1 - e0)
            if self.use_heading:
                gh = np.interp(grid[keep], rel_all, self.fixes[3])
                gh = (gh + np.pi) % (2 * np.pi) - np.pi
            else:
                gh, self.held = _held_heading(vx[keep], vy[keep], self.held)
            self.i0 = i1
            self._let_go(i1)
            yield Track(grid[keep], gx[keep], gy[keep], gh, gs[keep], accel[keep], jerk[keep])


def unwrap_next(p: np.ndarray, carry: tuple[float, float] | None) -> tuple[np.ndarray, tuple[float, float]]:
    """``np.unwrap`` of a sequence given a piece at a time: the piece unwrapped, and what the next piece
    needs (the last raw angle and the correction summed so far); the same bits as one ``np.unwrap``."""
    p = np.asarray(p, float)
    if not len(p):
        return p, carry  # type: ignore[return-value]
    prev = p[:1] if carry is None else np.array([carry[0]])
    dd = np.diff(np.concatenate([prev, p]))
    ddmod = np.mod(dd + np.pi, 2 * np.pi) - np.pi
    np.copyto(ddmod, np.pi, where=(ddmod == -np.pi) & (dd > 0))
    correct = ddmod - dd
    np.copyto(correct, 0, where=np.abs(dd) < np.pi)
    if carry is None:  # the first angle as it is, the rest corrected by the running sum
        summed = np.cumsum(correct[1:])
        up = np.concatenate([p[:1], p[1:] + summed])
        total = float(summed[-1]) if len(summed) else 0.0
    else:
        summed = np.cumsum(np.concatenate([[carry[1]], correct]))[1:]
        up = p + summed
        total = float(summed[-1])
    return up, (float(p[-1]), total)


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
    one pass whatever the chunk (:class:`Resampler`); the held standstill heading is carried over.
    Memory holds the fixes and one chunk, not the track."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        raise ValueError("a track needs at least two fixes")
    rel = t - t[0]
    n = int(np.floor(rel[-1] * rate_hz + 1e-6)) + 1
    given_speed = np.asarray(speed, float) if speed is not None and np.isfinite(speed).all() else None
    given_heading = (
        np.unwrap(np.asarray(heading, float)) if heading is not None and np.isfinite(heading).all() else None
    )
    r = Resampler(
        n, rate_hz, chord_beyond_m, chunk_states, None, given_heading is not None, given_speed is not None
    )
    yield from r.feed(rel, np.asarray(x, float), np.asarray(y, float), given_heading, given_speed, final=True)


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
