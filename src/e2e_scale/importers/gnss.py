"""``format=gnss``: plain GNSS traces, one CSV or Parquet file per session, to pose-only, map-less sessions.

Reads ``time_s`` (or ``timestamp``/``time``/``t``), ``lat`` (``latitude``), ``lon`` (``longitude``/``lng``),
optionally ``speed_mps`` (``speed``) and ``heading`` (``course``/``bearing``: degrees clockwise from
north, as receivers report it). Times are Unix seconds, seconds of an anonymised clock, or date-time
strings; dropouts longer than ``max_gap_s`` start a new session (``<file>-1``, ``-2``...). States are
resampled to 10 Hz in the tangent plane at each session's first fix; there is no map and no camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.geo.frames import wgs84_to_local
from e2e_scale.importers import gnss_stream
from e2e_scale.importers.base import UNKNOWN, Converted, Format, LazyStates, Session, Unit, UnitError
from e2e_scale.importers.gnss_columns import (
    numbers,
    parse_times,
    resolve_columns,
)
from e2e_scale.importers.records import last_record_complete
from e2e_scale.importers.tracks import (
    NOMINAL_RATE_HZ,
    clean_times,
    geodetic_chunks,
    on_chords,
    split_at_gaps,
    state_count,
)

SUFFIXES = (".csv", ".parquet")
log = logging.getLogger(__name__)

#: a trace losing more than this share of its fixes to ``max_gap_s`` (isolated fixes) is warned about
MAX_DROPPED = 0.10


@dataclass
class GnssFormat(Format):
    """GNSS traces (CSV/Parquet, one file per session): enough for geofencing, no map, no cameras."""

    _target_: str = "e2e_scale.importers.gnss.GnssFormat"
    name: str = "gnss"
    license: str = "as the traces' owner grants (plain files; no dataset licence is implied)"
    time_base: str = "auto"  # auto | unix | relative: how numeric times read (auto: unix above year 2000)
    max_gap_s: float = 5.0  # a dropout longer than this starts a new session [s]
    chord_beyond_m: float = 50.0  # between fixes further apart than this, states lie on the straight line [m]
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    region: str = UNKNOWN  # region written to sessions.parquet (traces do not say) [name]
    country: str = ""  # ISO 3166-1 alpha-2 of the traces; empty: unknown
    road_surface: str = UNKNOWN  # dry | wet | snow | unknown, for every session

    def check(self) -> None:
        if self.time_base not in ("auto", "unix", "relative"):
            raise UserError(f"format.time_base={self.time_base}: choose auto, unix or relative")
        if self.max_gap_s <= 0 or self.rate_hz <= 0 or self.chord_beyond_m <= 0:
            raise UserError("format (gnss): need max_gap_s > 0, rate_hz > 0 and chord_beyond_m > 0")

    def units(self, source: Path) -> list[Unit]:
        files = sorted(p for p in source.rglob("*") if p.is_file() and p.suffix.lower() in SUFFIXES)
        if not files:
            raise UserError(f"import format=gnss: no *.csv or *.parquet trace under {source}")
        stems = [p.stem for p in files]
        units = []
        for p in files:
            rel = p.relative_to(source)
            # a stem two files share gets its folder path too, so session ids stay unique
            uid = p.stem if stems.count(p.stem) == 1 else "_".join(rel.with_suffix("").parts)
            units.append(
                Unit(id=uid.replace("/", "_"), path=str(rel), weight=float(p.stat().st_size), key="gnss")
            )
        return units

    def dataset_version(self, source: Path) -> str:
        return "plain traces (no version)"

    def convert(self, source: Path, unit: Unit) -> Converted:
        """A trace streamed in chunks of ``gnss_stream.READ_ROWS`` rows (memory bounded whatever its size);
        one whose fixes are out of time order is read whole (:meth:`convert_whole`, the same output)."""
        path = source / unit.path
        if path.stat().st_size == 0:
            raise UnitError(f"import format=gnss: {path} is empty (0 bytes)", "empty")
        found = gnss_stream.scan(path, self, gnss_stream.READ_ROWS)
        if found is None:
            log.info("import format=gnss: %s: fixes out of time order, read whole to sort them", path)
            return self.convert_whole(source, unit)
        scan, cols = found
        conv = Converted()
        conv.count("csv_last_lines_without_newline_dropped", scan.lines_dropped)
        if not scan.rows:  # a header and no fix: nothing to convert, nothing wrong
            conv.count("traces_without_fixes")
            return conv
        conv.count("fixes_without_position", scan.without_position)
        conv.count("fixes_repeated_or_untimed", scan.untimed - scan.without_position)
        runs = scan.runs
        if len(runs) > 1:
            conv.count("gaps_split", len(runs) - 1)
        fixes = gnss_stream.Fixes(path, self, cols, gnss_stream.READ_ROWS, scan.cached)
        kept = 0
        for k, run in enumerate(runs):
            if run.fixes < 2:
                conv.count("fixes_isolated_by_gaps", run.fixes)
                continue
            kept += run.fixes
            conv.count("states_on_chords_between_far_fixes", run.chords)
            lazy = LazyStates(run.n(self.rate_hz), _streamed(fixes, run, self))
            conv.sessions.append(self._session(unit, k, len(runs), run.t0 if scan.absolute else None, lazy))
        conv.sampling = {"fixes": scan.rows, "fixes_kept": kept, "median_interval_s": scan.median_interval()}
        return conv

    def convert_whole(self, source: Path, unit: Unit) -> Converted:
        """The trace read whole and sorted by time: the reference the streamed path equals."""
        path = source / unit.path
        conv = Converted()
        df = read_trace(path, conv)
        cols = resolve_columns(list(df.columns), path)
        if not len(df):  # a header and no fix: nothing to convert, nothing wrong
            conv.count("traces_without_fixes")
            return conv
        lat = numbers(df[cols["lat"]], path, cols["lat"])
        lon = numbers(df[cols["lon"]], path, cols["lon"])
        t, absolute = parse_times(df[cols["time_s"]], self.time_base, path)
        bad = ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        conv.count("fixes_without_position", int(bad.sum()))
        if bad.any():
            t = np.where(bad, np.nan, t)
        order, dropped = clean_times(t)
        conv.count("fixes_repeated_or_untimed", dropped - int(bad.sum()))
        optional = {
            k: numbers(df[cols[k]], path, cols[k])[order] for k in ("speed_mps", "heading") if k in cols
        }
        speed, course = optional.get("speed_mps"), optional.get("heading")
        fixes = len(df)
        del df, optional  # a trace of millions of fixes: only its numbers stay while its states are made
        if len(order) != len(t) or (len(order) and (np.diff(order) != 1).any()):  # not in order already
            t, lat, lon = t[order], lat[order], lon[order]
        del order, bad
        runs = split_at_gaps(t, self.max_gap_s)
        if len(runs) > 1:
            conv.count("gaps_split", len(runs) - 1)
        kept = 0
        for k, run in enumerate(runs):
            if run.stop - run.start < 2:
                conv.count("fixes_isolated_by_gaps", run.stop - run.start)
                continue
            kept += run.stop - run.start
            rt, rlat, rlon = t[run], lat[run], lon[run]
            rcourse = None if course is None else course[run]
            rspeed = None if speed is None else speed[run]
            n = state_count(rt, self.rate_hz)
            conv.count("states_on_chords_between_far_fixes", self._on_chords(rt, rlat, rlon, n))
            lazy = LazyStates(n, self._states(rt, rlat, rlon, rcourse, rspeed))
            conv.sessions.append(self._session(unit, k, len(runs), rt[0] if absolute else None, lazy))
        conv.sampling = sampling(t, fixes, kept)
        return conv

    def _session(self, unit: Unit, k: int, runs: int, start_unix_s: float | None, lazy: LazyStates):
        """The ``k``-th of a trace's ``runs`` sessions (``<file>-<k>`` where a dropout split it)."""
        return Session(
            session_id=unit.id if runs == 1 else f"{unit.id}-{k}",
            track=None,
            lat=None,
            lon=None,
            region=self.region,
            country=self.country,
            start_time_utc=None if start_unix_s is None else _utc(start_unix_s),
            road_surface=self.road_surface,
            lazy=lazy,
        )

    def _states(self, t, lat, lon, course, speed):
        """A run of fixes' states, made chunk by chunk when written (a trace of millions of states)."""
        return lambda chunk_states: geodetic_chunks(
            t, lat, lon, course, speed, self.rate_hz, self.chord_beyond_m, chunk_states
        )

    def _on_chords(self, t: np.ndarray, lat: np.ndarray, lon: np.ndarray, n: int) -> int:
        """How many of a run's ``n`` states lie on chords between far fixes (counted a chunk of the
        grid at a time)."""
        from e2e_scale.logs.io import CHUNK_ROWS

        x, y = wgs84_to_local(lat, lon, float(lat[0]), float(lon[0]))
        rel = t - t[0]
        return sum(
            int(
                on_chords(
                    rel, x, y, np.arange(i, min(n, i + CHUNK_ROWS)) / self.rate_hz, self.chord_beyond_m
                ).sum()
            )
            for i in range(0, n, CHUNK_ROWS)
        )

    def review(self, sampling: list[dict]) -> tuple[dict, list[str]]:
        """The traces' fix intervals for the manifest, and one WARNING where traces are sampled more
        sparsely than ``max_gap_s`` allows or lose more than :data:`MAX_DROPPED` of their fixes."""
        if not sampling:
            return {}, []
        fixes = int(sum(s["fixes"] for s in sampling))
        dropped = int(sum(s["fixes"] - s["fixes_kept"] for s in sampling))
        intervals = np.array([s["median_interval_s"] for s in sampling], dtype=float)
        sparse = [
            s
            for s in sampling
            if s["median_interval_s"] > self.max_gap_s
            or s["fixes"] - s["fixes_kept"] > MAX_DROPPED * s["fixes"]
        ]
        summary = {
            "traces": len(sampling),
            "fixes": fixes,
            "fixes_dropped": dropped,
            "median_fix_interval_s": round(float(np.nanmedian(intervals)), 3)
            if np.isfinite(intervals).any()
            else None,
            "traces_sparse_for_max_gap_s": len(sparse),
        }
        if not sparse:
            return summary, []
        typical = float(np.nanmedian([s["median_interval_s"] for s in sparse]))
        suggest = max(self.max_gap_s * 2, float(np.ceil(3 * typical))) if np.isfinite(typical) else None
        line = (
            f"import format=gnss: {len(sparse)} of {len(sampling)} trace(s) are sampled more sparsely than "
            f"format.max_gap_s={self.max_gap_s:g} s keeps (median fix interval {typical:.3g} s) or lose more "
            f"than {MAX_DROPPED:.0%} of their fixes; {dropped} of {fixes} fixes dropped in all"
        )
        if suggest is not None:
            line += (
                f"; to keep them set format.max_gap_s={suggest:g} (docs/data-format.md, low-rate sessions)"
            )
        return summary, [line]


def _streamed(fixes, run, fmt: GnssFormat):
    """A run's states made from the second pass as they are written (``LazyStates.chunks``)."""
    return lambda chunk_states: gnss_stream.states(fixes, run, fmt, chunk_states)


def sampling(t: np.ndarray, fixes: int, kept: int) -> dict[str, float]:
    """A trace's sampling: fixes read and kept in sessions, and the median interval of its timed fixes [s]
    (NaN with fewer than two)."""
    steps = np.diff(t[np.isfinite(t)])
    median = float(np.median(steps)) if len(steps) else float("nan")
    return {"fixes": int(fixes), "fixes_kept": int(kept), "median_interval_s": median}


def _utc(unix_s: float):
    import pandas as pd

    return pd.Timestamp(round(unix_s * 1e6), unit="us", tz="UTC")


def read_trace(path: Path, conv: Converted | None = None):
    """A trace file as a DataFrame; one line naming the file when it cannot be read (empty, cut off
    mid-record, not CSV or Parquet). A CSV whose last line lacks its newline had that line dropped
    (counted): a record cut inside its last field still parses, with a wrong number."""
    import pandas as pd

    if path.stat().st_size == 0:
        raise UnitError(f"import format=gnss: {path} is empty (0 bytes)", "empty")
    try:
        if path.suffix.lower() == ".parquet":
            return pd.read_parquet(path)
        complete = last_record_complete(path, "import format=gnss")
        df = pd.read_csv(path)
    except UserError:
        raise
    except Exception as err:  # a damaged file: name it, never a traceback
        text = " ".join(str(err).split())
        raise UnitError(f"import format=gnss: cannot read {path}: {text}", "corrupt") from None
    if not complete:
        df = df.iloc[:-1]
        if conv is not None:
            conv.count("csv_last_lines_without_newline_dropped")
    return df


FORMAT = GnssFormat  # offered as format=gnss (importers.FORMATS)
