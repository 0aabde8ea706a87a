"""ODD bookkeeping shared by the split and the ladder: categories per state, hours per group, TV distance.

Every ODD dimension is measured in driving time, so a share is "fraction of hours", whatever the unit of
selection (session, cluster or segment) is. Road type, solar class and speed vary per state; the road
surface is a session attribute and is broadcast to the session's states.

A state whose class is unknown in a dimension (``unknown`` road type or surface, a null start time: no
solar class, a NaN speed) has no category there: balancing and the TV distances use the known classes
only, and :func:`unknown_shares` reports how much of each group's time is unknown per dimension.

Speed (paper §3.2 lists it with road type and solar elevation) is binned in 10 km/h bins as in the
appendix's speed histogram, the last bin open. The paper prints no speed target, so a dimension left out
of the targets (``POOL_DIMENSIONS``: speed) takes the pool's own mix as its target (:func:`resolve_targets`):
balancing then keeps every split and rung at the speed mix of the data it is cut from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from e2e_scale.geo.odd_classes import DAYLIGHT_CLASSES, ROAD_SURFACES, ROAD_TYPES, state_daylight

#: speed bin width [km/h] (the appendix histogram's) and the lower edge of the last, open bin [km/h]
SPEED_BIN_KMH = 10
SPEED_OPEN_KMH = 130
SPEED_BINS: tuple[str, ...] = (
    *(f"{lo}-{lo + SPEED_BIN_KMH}" for lo in range(0, SPEED_OPEN_KMH, SPEED_BIN_KMH)),
    f"{SPEED_OPEN_KMH}+",
)

#: ODD dimension -> its categories, in report order (names as in split.odd_targets)
DIMENSIONS: dict[str, tuple[str, ...]] = {
    "road_type": ROAD_TYPES,
    "daylight": DAYLIGHT_CLASSES,
    "surface": ROAD_SURFACES,
    "speed": SPEED_BINS,
}
#: dimensions whose target defaults to the pool's own mix when split.odd_targets leaves them out
POOL_DIMENSIONS = ("speed",)

#: the ego-state columns geofencing and ODD balancing read from a log folder (split, make-splits)
EGO_COLUMNS = ["session_id", "state_index", "timestamp_s", "lat", "lon", "road_type", "speed_mps"]


@dataclass(frozen=True)
class OddLayout:
    """Flat column layout of an ODD-hours matrix: one column per (dimension, category)."""

    dims: tuple[str, ...]
    categories: tuple[tuple[str, ...], ...]

    @property
    def columns(self) -> list[str]:
        return [f"{d}:{c}" for d, cats in zip(self.dims, self.categories, strict=True) for c in cats]

    @property
    def starts(self) -> np.ndarray:
        """Index of each dimension's first column (for np.add.reduceat)."""
        return np.cumsum([0, *[len(c) for c in self.categories[:-1]]])

    def target_vector(self, targets: Mapping[str, Mapping[str, float]]) -> np.ndarray:
        """Targets as one flat vector, each dimension normalised to sum to 1."""
        parts = []
        for d, cats in zip(self.dims, self.categories, strict=True):
            t = np.array([float(targets[d].get(c, 0.0)) for c in cats])
            parts.append(t / t.sum())
        return np.concatenate(parts)


LAYOUT = OddLayout(tuple(DIMENSIONS), tuple(DIMENSIONS.values()))


def check_targets(targets: Mapping[str, Mapping[str, float]], where: str) -> None:
    """Every dimension present (those of ``POOL_DIMENSIONS`` may be left out: the pool's mix), only known
    categories, shares >= 0 summing to 1 (within 1e-6)."""
    from e2e_scale.errors import UserError

    for d, cats in DIMENSIONS.items():
        if d not in targets and d in POOL_DIMENSIONS:
            continue
        if d not in targets:
            raise UserError(f"{where}.{d} is missing: give the target shares over {list(cats)}")
        mix = dict(targets[d])
        unknown = set(mix) - set(cats)
        if unknown or any(v < 0 for v in mix.values()) or abs(sum(mix.values()) - 1.0) > 1e-6:
            raise UserError(f"{where}.{d}: shares must be >= 0 over {list(cats)} and sum to 1 (got {mix})")
    extra = set(targets) - set(DIMENSIONS)
    if extra:
        raise UserError(f"{where}: unknown ODD dimension(s) {sorted(extra)}; known: {list(DIMENSIONS)}")


def resolve_targets(
    targets: Mapping[str, Mapping[str, float]], pool_hours: np.ndarray
) -> dict[str, dict[str, float]]:
    """Targets of every dimension: the given ones, and the pool's own mix (``pool_hours``, (columns,)
    hours of the data being split) for each dimension the targets leave out."""
    pool = shares_frame(np.asarray(pool_hours, float)[None, :], ["pool"]).iloc[0]
    out = {}
    for d, cats in DIMENSIONS.items():
        given = targets.get(d)
        out[d] = {c: float(given.get(c, 0.0)) if given is not None else float(pool[f"{d}:{c}"]) for c in cats}
    return out


def speed_bin_codes(speed_mps: np.ndarray) -> np.ndarray:
    """Index into ``SPEED_BINS`` of each speed (-1: not finite); negative speeds count as 0 km/h."""
    kmh = np.asarray(speed_mps, float) * 3.6
    ok = np.isfinite(kmh)
    code = np.full(len(kmh), -1, dtype=np.int64)
    code[ok] = np.minimum(np.maximum(kmh[ok], 0.0) // SPEED_BIN_KMH, len(SPEED_BINS) - 1).astype(np.int64)
    return code


def state_weights(session_codes: np.ndarray, timestamp_s: np.ndarray) -> np.ndarray:
    """Driving time each state stands for [s]: the time to the next state of its session (last: 0).

    So the weights of a session sum to its duration (last minus first timestamp), and any contiguous
    range of states has a well-defined duration. States must be sorted by session, then time.
    """
    w = np.zeros(len(timestamp_s))
    if len(w) > 1:
        dt = np.diff(timestamp_s)
        same = session_codes[1:] == session_codes[:-1]
        w[:-1] = np.where(same & np.isfinite(dt), np.maximum(dt, 0.0), 0.0)
    return w


def state_category_codes(sessions: pd.DataFrame, ego: pd.DataFrame) -> np.ndarray:
    """(n_states, n_dims) int8 category codes per state into ``LAYOUT`` (-1: unknown category).

    ``ego`` needs session_id, lat, lon, timestamp_s, road_type and speed_mps."""
    out = np.full((len(ego), len(LAYOUT.dims)), -1, dtype=np.int8)
    surface = ego["session_id"].map(sessions.set_index("session_id")["road_surface"])
    values = {"road_type": ego["road_type"].to_numpy(), "surface": surface.to_numpy()}
    speed = speed_bin_codes(ego["speed_mps"].to_numpy(float))
    values["speed"] = np.asarray((*SPEED_BINS, ""), dtype=object)[speed]  # -1 -> "": unknown
    ok = np.isfinite(ego["lat"].to_numpy()) & np.isfinite(ego["lon"].to_numpy())
    daylight = np.full(len(ego), None, dtype=object)
    if ok.any():
        daylight[ok] = state_daylight(sessions, ego[ok])
    values["daylight"] = daylight
    for j, (d, cats) in enumerate(zip(LAYOUT.dims, LAYOUT.categories, strict=True)):
        out[:, j] = pd.Categorical(values[d], categories=list(cats)).codes
    return out


def odd_hours(group: np.ndarray, n_groups: int, codes: np.ndarray, weights_s: np.ndarray) -> np.ndarray:
    """(n_groups, n_columns) hours per (dimension, category) for states labelled with ``group``."""
    ncol = len(LAYOUT.columns)
    out = np.zeros((n_groups, ncol))
    starts = LAYOUT.starts
    for j in range(codes.shape[1]):
        c = codes[:, j].astype(np.int64)
        known = c >= 0
        flat = group[known].astype(np.int64) * ncol + starts[j] + c[known]
        out += np.bincount(flat, weights=weights_s[known], minlength=n_groups * ncol).reshape(n_groups, ncol)
    return out / 3600.0


def unknown_shares(hours: np.ndarray, odd: np.ndarray) -> np.ndarray:
    """(n_groups, n_dims) share of each group's ``hours`` (n_groups,) that has no known class in each
    dimension: what ``odd`` (n_groups, columns; known classes only) leaves out. 0 for an empty group."""
    hours = np.atleast_1d(np.asarray(hours, float))
    known = np.add.reduceat(np.atleast_2d(odd), LAYOUT.starts, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(hours[:, None] > 0, 1.0 - known / hours[:, None], 0.0)
    return np.clip(share, 0.0, 1.0)


def tv_distance(hours: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Total-variation distance per row and dimension: 0.5 * sum |share - target| (1 for an empty row)."""
    hours = np.atleast_2d(hours)
    starts = LAYOUT.starts
    totals = np.add.reduceat(hours, starts, axis=1)
    idx = np.repeat(np.arange(len(starts)), [len(c) for c in LAYOUT.categories])
    with np.errstate(invalid="ignore", divide="ignore"):
        shares = hours / totals[:, idx]
    tv = 0.5 * np.add.reduceat(np.abs(shares - target), starts, axis=1)
    return np.where(totals > 0, tv, 1.0)


def shares_frame(hours: np.ndarray, index: list[str]) -> pd.DataFrame:
    """Hours matrix -> shares per dimension as a DataFrame with ``LAYOUT.columns``."""
    starts = LAYOUT.starts
    totals = np.add.reduceat(np.atleast_2d(hours), starts, axis=1)
    idx = np.repeat(np.arange(len(starts)), [len(c) for c in LAYOUT.categories])
    with np.errstate(invalid="ignore", divide="ignore"):
        shares = np.where(totals[:, idx] > 0, hours / totals[:, idx], 0.0)
    return pd.DataFrame(shares, index=index, columns=LAYOUT.columns)
