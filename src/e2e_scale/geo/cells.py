"""Trajectories -> the set of H3 cells they visit, with no cell skipped between consecutive fixes.

h3-py has no array-vectorised ``latlng_to_cell``; the fastest honest route measured here is its integer
API mapped over plain Python floats (``map`` over ``tolist()`` into ``np.fromiter``: no per-point Python
frame, no string ids), split into chunks over a process pool so every core converts. Gaps are closed by
densification: where two consecutive fixes of a session are more than ``max_gap_m`` apart, points are
interpolated every ``max_gap_m`` along the straight segment, so every cell the segment crosses over at
least ``max_gap_m`` is marked (with ``max_gap_m`` well under the cell edge, 24.9 m at resolution 11).
Any consecutive pair that still lands in two non-adjacent cells is joined with ``h3.grid_path_cells``.
"""

from __future__ import annotations

import logging
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from itertools import pairwise, repeat

import h3
import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

R_EARTH_M = 6_371_008.8
#: points per task sent to a worker process: large enough that pickling is noise, small enough that a
#: chunk of a streamed table (``logs.io.CHUNK_ROWS`` states) still goes to every core
CHUNK = 250_000
#: h3's Cython kernel behind ``h3.api.basic_int.latlng_to_cell``, called without the public wrapper's extra
#: Python frame (1.7 vs 1.4 M/s here); the public function if a later h3 moves it. Tests pin equality.
_latlng_to_cell = getattr(getattr(h3, "_cy", None), "latlng_to_cell", h3.api.basic_int.latlng_to_cell)


def latlng_to_cells(lat: np.ndarray, lon: np.ndarray, res: int) -> np.ndarray:
    """H3 cell (uint64) of every point, in one process. Coordinates must be finite and in WGS84."""
    n = len(lat)
    return np.fromiter(
        map(
            _latlng_to_cell, np.asarray(lat, float).tolist(), np.asarray(lon, float).tolist(), repeat(res, n)
        ),
        dtype=np.uint64,
        count=n,
    )


def _chunk_cells(args: tuple[np.ndarray, np.ndarray, int]) -> np.ndarray:
    return latlng_to_cells(*args)


def latlng_to_cells_parallel(lat: np.ndarray, lon: np.ndarray, res: int, workers: int = 2) -> np.ndarray:
    """:func:`latlng_to_cells` over ``workers`` processes (chunks of :data:`CHUNK` points)."""
    n = len(lat)
    if workers <= 1 or n < 2 * CHUNK:
        return latlng_to_cells(lat, lon, res)
    bounds = [*list(range(0, n, CHUNK)), n]
    tasks = [(lat[a:b], lon[a:b], res) for a, b in pairwise(bounds)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        parts = list(pool.map(_chunk_cells, tasks))
    return np.concatenate(parts)


def distance_m(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    """Equirectangular distance [m]: exact enough for fixes metres to kilometres apart."""
    phi = np.radians(0.5 * (lat1 + lat2))
    dlon = (lon2 - lon1 + 180.0) % 360.0 - 180.0
    return R_EARTH_M * np.hypot(np.radians(dlon) * np.cos(phi), np.radians(lat2 - lat1))


def densify(
    group: np.ndarray, lat: np.ndarray, lon: np.ndarray, max_gap_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert points so consecutive points of one group are at most ``max_gap_m`` apart (order kept)."""
    n = len(lat)
    if n < 2:
        return group, lat, lon
    same = group[1:] == group[:-1]
    d = distance_m(lat[:-1], lon[:-1], lat[1:], lon[1:])
    extra = np.where(same, np.maximum(np.ceil(d / max_gap_m).astype(np.int64) - 1, 0), 0)
    total = int(extra.sum())
    if total == 0:
        return group, lat, lon
    # position of every original point in the output: after all extras of the pairs before it
    pos = np.arange(n) + np.concatenate([[0], np.cumsum(extra)])
    out_group = np.empty(n + total, dtype=group.dtype)
    out_lat = np.empty(n + total)
    out_lon = np.empty(n + total)
    out_group[pos], out_lat[pos], out_lon[pos] = group, lat, lon
    pair = np.repeat(np.arange(n - 1), extra)
    first = np.concatenate([[0], np.cumsum(extra)[:-1]])
    k = np.arange(total) - np.repeat(first, extra) + 1  # 1..extra within each pair
    t = k / (extra[pair] + 1.0)
    dlon = (lon[pair + 1] - lon[pair] + 180.0) % 360.0 - 180.0
    filled = pos[pair] + k
    out_group[filled] = group[pair]
    out_lat[filled] = lat[pair] + t * (lat[pair + 1] - lat[pair])
    out_lon[filled] = (lon[pair] + t * dlon + 180.0) % 360.0 - 180.0
    return out_group, out_lat, out_lon


@dataclass(frozen=True)
class Incidences:
    """Unique (session, cell) pairs: ``session`` indexes the caller's session table."""

    session: np.ndarray  # int64
    cell: np.ndarray  # uint64 H3 index
    points: int  # lat/lon -> cell conversions made (fixes plus densified points)
    path_fills: int  # consecutive pairs joined with grid_path_cells


def _fill_paths(group: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Cells between consecutive points of a group that landed in non-adjacent cells (rare)."""
    diff = np.flatnonzero((group[1:] == group[:-1]) & (cells[1:] != cells[:-1]))
    extra_g: list[int] = []
    extra_c: list[int] = []
    fills = 0
    for i in diff.tolist():
        a, b = int(cells[i]), int(cells[i + 1])
        if h3.api.basic_int.are_neighbor_cells(a, b):
            continue
        try:
            path = h3.api.basic_int.grid_path_cells(a, b)
        except h3.H3BaseException:  # across a pentagon or icosahedron face: nothing better to do
            continue
        fills += 1
        extra_c.extend(path)
        extra_g.extend([int(group[i])] * len(path))
    return np.asarray(extra_g, dtype=np.int64), np.asarray(extra_c, dtype=np.uint64), fills


@dataclass(frozen=True)
class CellParts:
    """The cells of some whole sessions before de-duplication: run starts (a session's consecutive repeats
    dropped) and the ``grid_path_cells`` fills, kept apart so parts of many chunks merge into exactly the
    incidences of one call over all sessions (:func:`merge_parts`)."""

    session: np.ndarray  # int64, sorted (the caller's session codes)
    cell: np.ndarray  # uint64
    fill_session: np.ndarray  # int64
    fill_cell: np.ndarray  # uint64
    points: int
    path_fills: int


def session_cell_parts(
    session: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    res: int = 11,
    max_gap_m: float = 5.0,
    workers: int = 2,
) -> CellParts:
    """The cells of whole sessions (points sorted by session and time, finite, in WGS84), not yet unique."""
    g, la, lo = densify(
        np.asarray(session, dtype=np.int64), np.asarray(lat, float), np.asarray(lon, float), max_gap_m
    )
    cells = latlng_to_cells_parallel(la, lo, res, workers)
    points = len(cells)
    fill_g, fill_c, fills = _fill_paths(g, cells) if len(cells) > 1 else (g[:0], cells[:0], 0)
    # consecutive repeats first (10 Hz fixes stay ~20 states in a cell); the hash-based unique in merge_parts
    keep = np.ones(len(cells), dtype=bool)
    keep[1:] = (cells[1:] != cells[:-1]) | (g[1:] != g[:-1])
    # unique pairs of this part already (its sessions are whole, so no other part holds them): what the
    # merge keeps of many chunks is then the incidences, not every run start of every state (same order)
    runs = pd.DataFrame({"session": g[keep], "cell": cells[keep].astype(np.uint64)}).drop_duplicates()
    fill = pd.DataFrame({"session": fill_g, "cell": np.asarray(fill_c).astype(np.uint64)})
    seen = pd.MultiIndex.from_frame(runs)
    fill = fill[~pd.MultiIndex.from_frame(fill).isin(seen)].drop_duplicates()
    return CellParts(
        runs["session"].to_numpy(),
        runs["cell"].to_numpy(np.uint64),
        fill["session"].to_numpy(),
        fill["cell"].to_numpy(np.uint64),
        points,
        fills,
    )


def merge_parts(parts: list[CellParts]) -> Incidences:
    """Unique (session, cell) pairs of parts that each hold whole sessions, in any order: the same
    incidences, in the same order, as one :func:`session_cells` call over all their points."""
    if not parts:
        return Incidences(np.zeros(0, np.int64), np.zeros(0, np.uint64), 0, 0)

    def by_session(g: list[np.ndarray], c: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        g_all, c_all = np.concatenate(g), np.concatenate(c)
        if len(parts) == 1:
            return g_all, c_all
        order = np.argsort(g_all, kind="stable")  # parts' sessions are whole: their own order is kept
        return g_all[order], c_all[order]

    g, c = by_session([p.session for p in parts], [p.cell for p in parts])
    fg, fc = by_session([p.fill_session for p in parts], [p.fill_cell for p in parts])
    pairs = pd.DataFrame(
        {"session": np.concatenate([g, fg]), "cell": np.concatenate([c, fc]).astype(np.uint64)}
    ).drop_duplicates(ignore_index=True)
    return Incidences(
        pairs["session"].to_numpy(),
        pairs["cell"].to_numpy(np.uint64),
        sum(p.points for p in parts),
        sum(p.path_fills for p in parts),
    )


def session_cells(
    session: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    res: int = 11,
    max_gap_m: float = 5.0,
    workers: int = 2,
) -> Incidences:
    """Every cell each session visits. Points must be sorted by session and time, finite and in WGS84."""
    return merge_parts([session_cell_parts(session, lat, lon, res, max_gap_m, workers)])
