"""``format=gnss``: plain GNSS traces, one CSV or Parquet file per session, to pose-only, map-less sessions.

Reads ``time_s`` (or ``timestamp``/``time``/``t``), ``lat`` (``latitude``), ``lon`` (``longitude``/``lng``),
optionally ``speed_mps`` (``speed``) and ``heading`` (``course``/``bearing``: degrees clockwise from
north, as receivers report it). Times are Unix seconds, seconds of an anonymised clock, or date-time
strings; dropouts longer than ``max_gap_s`` start a new session (``<file>-1``, ``-2``...). States are
resampled to 10 Hz in the tangent plane at each session's first fix; there is no map and no camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from e2e_scale.errors import UserError
from e2e_scale.importers.base import UNKNOWN, Converted, Format, Session, Unit
from e2e_scale.importers.tracks import NOMINAL_RATE_HZ, clean_times, geodetic_track, split_at_gaps

ALIASES: dict[str, tuple[str, ...]] = {
    "time_s": ("time_s", "timestamp", "time", "t", "timestamp_s", "utc"),
    "lat": ("lat", "latitude"),
    "lon": ("lon", "longitude", "lng", "long"),
    "speed_mps": ("speed_mps", "speed"),
    "heading": ("heading", "course", "bearing", "heading_deg"),
}
SUFFIXES = (".csv", ".parquet")
#: numeric times above this are Unix seconds (after 2000-01-01); an anonymised clock stays far below
UNIX_2000_S = 946_684_800.0
#: numeric times above this (the year 2920 in seconds) are milliseconds or finer: refused, not guessed
TOO_LARGE_S = 3e10


@dataclass
class GnssFormat(Format):
    """GNSS traces (CSV/Parquet, one file per session): enough for geofencing, no map, no cameras."""

    _target_: str = "e2e_scale.importers.gnss.GnssFormat"
    name: str = "gnss"
    license: str = "as the traces' owner grants (plain files; no dataset licence is implied)"
    time_base: str = "auto"  # auto | unix | relative: how numeric times read (auto: unix above year 2000)
    max_gap_s: float = 5.0  # a dropout longer than this starts a new session [s]
    rate_hz: float = NOMINAL_RATE_HZ  # rate the states are resampled to [Hz]
    region: str = UNKNOWN  # region written to sessions.parquet (traces do not say) [name]
    country: str = ""  # ISO 3166-1 alpha-2 of the traces; empty: unknown
    road_surface: str = UNKNOWN  # dry | wet | snow | unknown, for every session

    def check(self) -> None:
        if self.time_base not in ("auto", "unix", "relative"):
            raise UserError(f"format.time_base={self.time_base}: choose auto, unix or relative")
        if self.max_gap_s <= 0 or self.rate_hz <= 0:
            raise UserError("format (gnss): need max_gap_s > 0 and rate_hz > 0")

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
        path = source / unit.path
        df = read_trace(path)
        cols = resolve_columns(list(df.columns), path)
        conv = Converted()
        lat = df[cols["lat"]].to_numpy(dtype=float)
        lon = df[cols["lon"]].to_numpy(dtype=float)
        t, absolute = parse_times(df[cols["time_s"]], self.time_base, path)
        bad = ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        conv.count("fixes_without_position", int(bad.sum()))
        t = np.where(bad, np.nan, t)
        order, dropped = clean_times(t)
        conv.count("fixes_repeated_or_untimed", dropped - int(bad.sum()))
        speed = df[cols["speed_mps"]].to_numpy(float)[order] if "speed_mps" in cols else None
        course = df[cols["heading"]].to_numpy(float)[order] if "heading" in cols else None
        t, lat, lon = t[order], lat[order], lon[order]
        runs = split_at_gaps(t, self.max_gap_s)
        if len(runs) > 1:
            conv.count("gaps_split", len(runs) - 1)
        for k, run in enumerate(runs):
            if run.stop - run.start < 2:
                conv.count("fixes_isolated_by_gaps", run.stop - run.start)
                continue
            track, glat, glon = geodetic_track(
                t[run],
                lat[run],
                lon[run],
                None if course is None else course[run],
                None if speed is None else speed[run],
                self.rate_hz,
            )
            conv.sessions.append(
                Session(
                    session_id=unit.id if len(runs) == 1 else f"{unit.id}-{k}",
                    track=track,
                    lat=glat,
                    lon=glon,
                    region=self.region,
                    country=self.country,
                    start_time_utc=_utc(t[run][0]) if absolute else None,
                    road_surface=self.road_surface,
                )
            )
        return conv


def _utc(unix_s: float):
    import pandas as pd

    return pd.Timestamp(round(unix_s * 1e6), unit="us", tz="UTC")


def read_trace(path: Path):
    """A trace file as a DataFrame; one line naming the file when it cannot be read."""
    import pandas as pd

    try:
        if path.suffix.lower() == ".parquet":
            return pd.read_parquet(path)
        return pd.read_csv(path)
    except Exception as err:  # a damaged file: name it, never a traceback
        raise UserError(f"import format=gnss: cannot read {path}: {err}") from None


def resolve_columns(columns: list[str], path: Path) -> dict[str, str]:
    """The trace's column for each field (aliases, case-insensitive); time, lat and lon are required."""
    lower = {c.strip().lower(): c for c in columns}
    found = {}
    for field_name, names in ALIASES.items():
        for n in names:
            if n in lower:
                found[field_name] = lower[n]
                break
    missing = [f for f in ("time_s", "lat", "lon") if f not in found]
    if missing:
        raise UserError(
            f"import format=gnss: {path} has no column for {', '.join(missing)} (columns: "
            f"{', '.join(columns)}); name them time_s/lat/lon (or timestamp/latitude/longitude)"
        )
    return found


def parse_times(column, time_base: str, path: Path):
    """(seconds as float64, whether they are Unix seconds): date-times and Unix seconds give start times;
    an anonymised clock (``relative``, or small numbers under ``auto``) gives none, never an invented date."""
    import pandas as pd

    if pd.api.types.is_numeric_dtype(column):
        t = column.to_numpy(dtype=float)
        finite = t[np.isfinite(t)]
        if finite.size == 0:
            raise UserError(f"import format=gnss: {path}: the time column holds no number")
        if finite.max() > TOO_LARGE_S:
            raise UserError(
                f"import format=gnss: {path}: times up to {finite.max():.3g} look like milli- or "
                "microseconds; write seconds in the time column"
            )
        return t, time_base == "unix" or (time_base == "auto" and finite.min() > UNIX_2000_S)
    try:
        stamps = pd.to_datetime(column, utc=True)  # naive strings are read as UTC (docs/importers.md)
    except (ValueError, TypeError) as err:
        raise UserError(f"import format=gnss: {path}: cannot read the time column as dates ({err})") from None
    if time_base == "relative":
        raise UserError(f"import format=gnss: {path}: time_base=relative needs a numeric time column")
    seconds = (stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)
    return seconds.to_numpy(dtype=float, na_value=np.nan), True


FORMAT = GnssFormat  # offered as format=gnss (importers.FORMATS)
