"""``format=gnss``'s columns: the aliases of each field, and a column read as numbers or as times."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.importers.base import UnitError

ALIASES: dict[str, tuple[str, ...]] = {
    "time_s": ("time_s", "timestamp", "time", "t", "timestamp_s", "utc"),
    "lat": ("lat", "latitude"),
    "lon": ("lon", "longitude", "lng", "long"),
    "speed_mps": ("speed_mps", "speed"),
    "heading": ("heading", "course", "bearing", "heading_deg"),
}
#: numeric times above this are Unix seconds (after 2000-01-01); an anonymised clock stays far below
UNIX_2000_S = 946_684_800.0
#: numeric times above this (the year 2920 in seconds) are milliseconds or finer: refused, not guessed
TOO_LARGE_S = 3e10


def numbers(column, path: Path, name: str, offset: int = 0) -> np.ndarray:
    """A column as float64 (empty cells NaN); a UnitError naming the first value that is not a number
    (``offset``: rows of the file before the column's first, where it is a chunk)."""
    if pd.api.types.is_numeric_dtype(column):
        return column.to_numpy(dtype=float)
    values = pd.to_numeric(column, errors="coerce")
    bad = values.isna() & column.notna() & (column.astype(str).str.strip() != "")
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise UnitError(
            f"import format=gnss: {path}: column {name} holds {column.iloc[row]!r} (row "
            f"{offset + row + 1}), not a number ({int(bad.sum())} such values)",
            "bad_values",
        )
    return values.to_numpy(dtype=float)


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
        raise UnitError(
            f"import format=gnss: {path} has no column for {', '.join(missing)} (columns: "
            f"{', '.join(map(str, columns))}); name them time_s/lat/lon (or timestamp/latitude/longitude)",
            "missing_columns",
        )
    return found


def parse_times(column, time_base: str, path: Path):
    """(seconds as float64, whether they are Unix seconds): date-times and Unix seconds give start times;
    an anonymised clock (``relative``, or small numbers under ``auto``) gives none, never an invented date."""
    if pd.api.types.is_numeric_dtype(column):
        t = column.to_numpy(dtype=float)
        finite = t[np.isfinite(t)]
        if finite.size == 0:
            raise UnitError(f"import format=gnss: {path}: the time column holds no number", "bad_values")
        if finite.max() > TOO_LARGE_S:
            raise UnitError(
                f"import format=gnss: {path}: times up to {finite.max():.3g} look like milli- or "
                "microseconds; write seconds in the time column",
                "bad_values",
            )
        return t, time_base == "unix" or (time_base == "auto" and finite.min() > UNIX_2000_S)
    as_numbers = pd.to_numeric(column, errors="coerce")
    if as_numbers.notna().sum() * 2 > column.notna().sum():  # numbers and a few that are not: name one
        return parse_times(pd.Series(numbers(column, path, str(column.name))), time_base, path)
    try:
        stamps = pd.to_datetime(column, utc=True)  # naive strings are read as UTC (docs/importers.md)
    except (ValueError, TypeError) as err:
        text = " ".join(str(err).split())
        raise UnitError(
            f"import format=gnss: {path}: cannot read the time column as dates ({text})", "bad_values"
        ) from None
    if time_base == "relative":
        raise UserError(f"import format=gnss: {path}: time_base=relative needs a numeric time column")
    seconds = (stamps - pd.Timestamp(0, tz="UTC")) / pd.Timedelta(seconds=1)
    return seconds.to_numpy(dtype=float, na_value=np.nan), True
