"""``format=gnss`` in bounded memory: a trace read :data:`READ_ROWS` rows at a time, never whole.

A first pass reads the file a chunk at a time and keeps, of its fixes, only what the sessions need
before any state is made: the runs between dropouts (first and last fix, their count), the counts of
what was dropped, the distinct fix intervals (the median the manifest states), the states on chords and
each run's heading before its first movement. The states are then made as they are written: a second
pass reads the file again and feeds each run's fixes to a :class:`~e2e_scale.importers.tracks.Resampler`,
which gives the same bits as the whole-file path. A trace whose timed fixes are not in time order cannot
be streamed (its runs are only known once it is sorted): :func:`scan` says so and the caller reads it
whole. A file read in one chunk is not read twice (its cleaned fixes are kept from the first pass).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.geo.frames import local_to_wgs84, wgs84_to_local
from e2e_scale.importers.base import UnitError
from e2e_scale.importers.gnss_columns import TOO_LARGE_S, UNIX_2000_S, numbers, parse_times, resolve_columns
from e2e_scale.importers.records import last_record_complete
from e2e_scale.importers.tracks import Resampler, unwrap_next

#: rows of a trace read at a time [rows]
READ_ROWS = 100_000
#: a probe's state chunk while it looks for a run's first movement [states]
PROBE_STATES = 4096


@dataclass
class Run:
    """Fixes between two dropouts, as the first pass saw them (indices count the cleaned fixes)."""

    start: int
    stop: int
    t0: float
    t1: float
    lat0: float
    lon0: float
    speed_ok: bool = True  # every fix has a finite speed (then the states use it)
    heading_ok: bool = True  # every fix has a finite course
    chords: int = 0  # states between fixes further apart than chord_beyond_m, so far
    last: tuple[float, float, float] | None = None  # (rel t, x, y) of the run's last fix so far
    last_far: bool = False  # whether the run's last step is longer than chord_beyond_m
    probe: Resampler | None = None
    held: float | None = None

    @property
    def fixes(self) -> int:
        return self.stop - self.start

    def n(self, rate_hz: float) -> int:
        return int(np.floor((self.t1 - self.t0) * rate_hz + 1e-6)) + 1


@dataclass
class Scan:
    """What the first pass found."""

    rows: int = 0
    without_position: int = 0
    untimed: int = 0  # fixes without a finite time, or repeating the previous one (bad positions included)
    lines_dropped: int = 0  # a CSV's last line without its newline
    absolute: bool = False
    runs: list[Run] = field(default_factory=list)
    values: np.ndarray = field(default_factory=lambda: np.empty(0))  # distinct fix intervals [s]
    counts: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    cached: list[dict[str, np.ndarray]] | None = None  # the cleaned fixes of a file read in one chunk
    columns: dict[str, str] = field(default_factory=dict)  # the trace's column for each field

    def median_interval(self) -> float:
        """``np.median`` of every interval between consecutive cleaned fixes, from their distinct values."""
        total = int(self.counts.sum())
        if not total:
            return float("nan")
        cum = np.cumsum(self.counts)
        lo = float(self.values[np.searchsorted(cum, (total - 1) // 2, side="right")])
        hi = float(self.values[np.searchsorted(cum, total // 2, side="right")])
        return float(np.mean([lo, hi])) if total % 2 == 0 else lo


def columns(path: Path, resolve) -> dict[str, str]:
    """The trace's columns for each field (``resolve``: resolve_columns), from its header alone."""
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            names = pq.ParquetFile(path).schema_arrow.names
        else:
            names = list(pd.read_csv(path, nrows=0).columns)
    except Exception as err:  # a damaged file: name it, never a traceback
        text = " ".join(str(err).split())
        raise UnitError(f"import format=gnss: cannot read {path}: {text}", "corrupt") from None
    return resolve(names, path)


def frames(
    path: Path, cols: dict[str, str] | None, rows: int, scan: Scan | None = None
) -> Iterator[pd.DataFrame]:
    """The trace's needed columns (every one with ``cols`` None) ``rows`` rows at a time, as
    ``pandas.read_csv``/``read_parquet`` read the whole file (a CSV's last line without its newline
    dropped, counted in ``scan``)."""
    needed = None if cols is None else list(dict.fromkeys(cols.values()))
    try:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            for batch in pq.ParquetFile(path).iter_batches(batch_size=rows, columns=needed):
                yield batch.to_pandas()
            return
        complete = last_record_complete(path, "import format=gnss")
        if not complete and scan is not None:
            scan.lines_dropped += 1
        held = None
        for df in pd.read_csv(path, usecols=needed, chunksize=rows):
            if held is not None:
                yield held
            held = df
        if held is not None:
            yield held if complete else held.iloc[:-1]
    except UserError:
        raise
    except Exception as err:
        text = " ".join(str(err).split())
        raise UnitError(f"import format=gnss: cannot read {path}: {text}", "corrupt") from None


def cleaned(
    path: Path, fmt, cols: dict[str, str] | None, rows: int, scan: Scan
) -> Iterator[dict[str, np.ndarray]]:
    """The trace's fixes a chunk at a time as the whole-file path keeps them: a position in range, a
    finite time, later than the fix before (a repeat dropped); counts go to ``scan``. Stops early, with
    ``scan.runs`` set to None, at a fix earlier than the one before: such a trace is read whole.
    ``cols`` None: the columns are found from the first chunk's header (``scan.columns``)."""
    prev: float | None = None
    low = np.inf
    any_time = False
    offset = 0
    for df in frames(path, cols, rows, scan):
        if cols is None:  # a CSV's header, from its first chunk (no read of its own)
            cols = scan.columns = resolve_columns(list(df.columns), path)
        m = len(df)
        lat = numbers(df[cols["lat"]], path, cols["lat"], offset)
        lon = numbers(df[cols["lon"]], path, cols["lon"], offset)
        column = df[cols["time_s"]]
        if pd.api.types.is_numeric_dtype(column):
            t = column.to_numpy(dtype=float)
            finite = t[np.isfinite(t)]
            if finite.size:
                any_time = True
                low = min(low, float(finite.min()))
                if finite.max() > TOO_LARGE_S:
                    raise UnitError(
                        f"import format=gnss: {path}: times up to {finite.max():.3g} look like milli- or "
                        "microseconds; write seconds in the time column",
                        "bad_values",
                    )
        elif m:
            t, absolute = parse_times(column, fmt.time_base, path)
            any_time = True
            low = min(low, -np.inf if absolute else np.inf)
        else:
            t = np.empty(0)
        optional = {
            k: numbers(df[cols[k]], path, cols[k], offset) for k in ("speed_mps", "heading") if k in cols
        }
        scan.rows += m
        offset += m
        bad = ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        scan.without_position += int(bad.sum())
        t = np.where(bad, np.nan, t)
        idx = np.flatnonzero(np.isfinite(t))
        tk = t[idx]
        steps = np.diff(tk if prev is None else np.concatenate([[prev], tk]))
        if (steps < 0).any():
            scan.runs = None  # type: ignore[assignment]
            return
        new = np.ones(len(tk), bool)
        if prev is None:
            new[1:] = steps > 0
        else:
            new = steps > 0
        scan.untimed += m - int(new.sum())
        idx = idx[new]
        if len(idx):
            prev = float(t[idx[-1]])
        yield {
            "t": t[idx],
            "lat": lat[idx],
            "lon": lon[idx],
            **{k: v[idx] for k, v in optional.items()},
        }
    if scan.rows and not any_time:
        raise UnitError(f"import format=gnss: {path}: the time column holds no number", "bad_values")
    scan.absolute = fmt.time_base == "unix" or (fmt.time_base == "auto" and low > UNIX_2000_S)
    if low == -np.inf:  # date-times
        scan.absolute = True


def _first_state_at_or_after(rel: np.ndarray, rate_hz: float) -> np.ndarray:
    """For each time, the first grid state k (time k / rate_hz) at or after it, as the grid's own floats
    compare."""
    k = np.ceil(rel * rate_hz).astype(np.int64)
    k -= ((k - 1) / rate_hz >= rel).astype(np.int64)
    k += (k / rate_hz < rel).astype(np.int64)
    return k


def _chord_states(r: np.ndarray, x: np.ndarray, y: np.ndarray, rate_hz: float, beyond_m: float) -> int:
    """States at grid times in [r[0], r[-1]) that lie between two fixes more than ``beyond_m`` apart
    (``tracks.on_chords``, counted per step without making the grid)."""
    far = np.hypot(np.diff(x), np.diff(y)) > beyond_m
    if not far.any():
        return 0
    k = _first_state_at_or_after(r, rate_hz)
    return int(np.diff(k)[far].sum())


def scan(path: Path, fmt, rows: int = READ_ROWS) -> tuple[Scan, dict[str, str]] | None:
    """The first pass over a trace (module docstring); None where its fixes are not in time order."""
    parquet = path.suffix.lower() == ".parquet"
    cols = columns(path, resolve_columns) if parquet else None  # a CSV's from its first chunk
    out = Scan(columns=cols or {})
    kept: list[dict[str, np.ndarray]] | None = []  # the first chunk's fixes, while it is the only one
    prev_t: float | None = None
    run: Run | None = None
    intervals: list[tuple[np.ndarray, np.ndarray]] = []
    rate, beyond = fmt.rate_hz, fmt.chord_beyond_m

    for chunk in cleaned(path, fmt, cols, rows, out):
        if out.runs is None:
            return None
        if kept is not None:
            kept = [chunk] if not kept else None
        t = chunk["t"]
        if not len(t):
            continue
        before = np.diff(t, prepend=np.nan if prev_t is None else prev_t)  # step from the fix before
        steps = before[np.isfinite(before)]
        values, counts = np.unique(steps, return_counts=True)
        intervals.append((values, counts))
        if sum(len(v) for v, _ in intervals) > 4 * len(values) + 1024:
            out.values, out.counts = _merge([(out.values, out.counts), *intervals])
            intervals = []
        starts = np.flatnonzero(~(before <= fmt.max_gap_s))  # NaN (the first fix) starts a run too
        new_run = {int(s) for s in starts}
        bounds = [0, *sorted(new_run - {0}), len(t)]
        for a, b in itertools.pairwise(bounds):
            if a in new_run:
                if run is not None:
                    _close(run, rate, beyond)
                base = out.runs[-1].stop if out.runs else 0
                run = Run(
                    base, base, float(t[a]), float(t[a]), float(chunk["lat"][a]), float(chunk["lon"][a])
                )
                run.probe = Resampler(2**62, rate, beyond, PROBE_STATES, None)  # its n is set at the end
                out.runs.append(run)
            assert run is not None
            _extend(run, {k: v[a:b] for k, v in chunk.items()}, rate, beyond)
        prev_t = float(t[-1])
    if out.runs is None:
        return None
    if run is not None:
        _close(run, rate, beyond)
    out.values, out.counts = _merge([(out.values, out.counts), *intervals])
    out.cached = kept
    return out, out.columns


def _merge(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    values = np.concatenate([v for v, _ in pairs])
    counts = np.concatenate([c for _, c in pairs]).astype(np.int64)
    if not len(values):
        return np.empty(0), np.empty(0, dtype=np.int64)
    unique, inverse = np.unique(values, return_inverse=True)
    return unique, np.bincount(inverse, weights=counts, minlength=len(unique)).astype(np.int64)


def _extend(run: Run, fixes: dict[str, np.ndarray], rate: float, beyond: float) -> None:
    """Add a piece of a run's fixes: its chords, its probe for the first movement, its flags."""
    t = fixes["t"]
    rel = t - run.t0
    x, y = wgs84_to_local(fixes["lat"], fixes["lon"], run.lat0, run.lon0)
    if "speed_mps" in fixes:
        run.speed_ok &= bool(np.isfinite(fixes["speed_mps"]).all())
    if "heading" in fixes:
        run.heading_ok &= bool(np.isfinite(fixes["heading"]).all())
    r, px, py = rel, x, y
    if run.last is not None:
        r = np.concatenate([[run.last[0]], rel])
        px, py = np.concatenate([[run.last[1]], x]), np.concatenate([[run.last[2]], y])
    if len(r) >= 2:
        run.chords += _chord_states(r, px, py, rate, beyond)
        run.last_far = bool(np.hypot(px[-1] - px[-2], py[-1] - py[-2]) > beyond)
    if run.probe is not None and run.held is None:
        run.held = run.probe.find_held(rel, x, y, let_go=True)
        if run.held is not None:
            run.probe = None
    run.stop += len(t)
    run.t1 = float(t[-1])
    run.last = (float(rel[-1]), float(x[-1]), float(y[-1]))


def _close(run: Run, rate: float, beyond: float) -> None:
    """A run ends: its state count is known, so its last states' chords and its first movement."""
    if run.fixes < 2:
        run.probe = None
        return
    n = run.n(rate)
    rel_last = run.last[0] if run.last else 0.0
    if run.last_far:  # states at or after the last fix belong to the last step (tracks.on_chords)
        k = int(_first_state_at_or_after(np.array([rel_last]), rate)[0])
        run.chords += max(0, n - k)
    if run.held is None and run.probe is not None:
        run.probe.n = n
        run.held = run.probe.find_held(np.empty(0), np.empty(0), np.empty(0), final=True, let_go=True)
    run.probe = None


class Fixes:
    """The trace's cleaned fixes again for the second pass, a chunk at a time from a cursor the sessions
    share (they are written one after another, in run order): the file is read once more in all, or
    from its start again where a session is asked for out of order."""

    def __init__(self, path: Path, fmt, cols: dict[str, str], rows: int, cached: list | None) -> None:
        self.path, self.fmt, self.cols, self.rows, self.cached = path, fmt, cols, rows, cached
        self.it: Iterator[dict[str, np.ndarray]] | None = None
        self.cur: tuple[int, dict[str, np.ndarray]] | None = None  # (index of its first fix, the chunk)

    def _restart(self) -> None:
        source = (
            self.cached
            if self.cached is not None
            else cleaned(self.path, self.fmt, self.cols, self.rows, Scan())
        )
        self.it, self.cur, self.next_at = iter(source), None, 0
        self._advance()

    def _advance(self) -> None:
        assert self.it is not None
        chunk = next(self.it, None)
        if chunk is None:
            self.cur = None
            return
        self.cur = (self.next_at, chunk)
        self.next_at += len(chunk["t"])

    def between(self, start: int, stop: int) -> Iterator[dict[str, np.ndarray]]:
        """The cleaned fixes ``start`` to ``stop`` (indices of the first pass), in pieces."""
        if self.it is None or self.cur is None or start < self.cur[0]:
            self._restart()
        while self.cur is not None:
            g0, chunk = self.cur
            g1 = g0 + len(chunk["t"])
            if g1 > start:
                a, b = max(start, g0) - g0, min(stop, g1) - g0
                if b > a:
                    yield {k: v[a:b] for k, v in chunk.items()}
            if g1 >= stop:
                return
            self._advance()


def states(fixes: Fixes, run: Run, fmt, chunk_states: int) -> Iterator[tuple]:
    """A run's (track, lat, lon) chunks from the second pass (tracks.geodetic_chunks' rows)."""
    r = Resampler(
        run.n(fmt.rate_hz),
        fmt.rate_hz,
        fmt.chord_beyond_m,
        chunk_states,
        run.held,
        run.heading_ok and "heading" in fixes.cols,
        run.speed_ok and "speed_mps" in fixes.cols,
    )
    carry = None
    pieces = fixes.between(run.start, run.stop)
    for piece in _iter_then_end(pieces):
        final = piece is None
        if final:
            tracks = r.feed(np.empty(0), np.empty(0), np.empty(0), final=True)
        else:
            rel = piece["t"] - run.t0
            x, y = wgs84_to_local(piece["lat"], piece["lon"], run.lat0, run.lon0)
            heading = None
            if r.use_heading:
                heading, carry = unwrap_next(np.radians(90.0 - piece["heading"]), carry)
            tracks = r.feed(rel, x, y, heading, piece.get("speed_mps"))
        for track in tracks:
            glat, glon = local_to_wgs84(track.x, track.y, run.lat0, run.lon0)
            yield track, np.asarray(glat), np.asarray(glon)


def _iter_then_end(pieces: Iterator) -> Iterator:
    yield from pieces
    yield None
