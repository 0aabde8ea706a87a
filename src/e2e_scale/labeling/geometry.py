"""Geometry of labeling: turn angles of lanelets, the driven-distance frame, where the ego crosses lanes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import shapely

from e2e_scale.labeling.angles import wrap

if TYPE_CHECKING:
    from e2e_scale.labeling.graph import LaneGraph


def fit_heading(points: np.ndarray) -> float:
    """Heading of the line through points (first to last point: a chord) [rad]."""
    d = points[-1] - points[0]
    return float(np.arctan2(d[1], d[0]))


def local_turn_angle(graph: LaneGraph, lane: int, tangent_m: float) -> float:
    """Signed heading change across a lane between its entry and exit tangents (left positive) [deg]."""
    c, arc = graph.centers[lane], graph.arcs[lane]
    if len(c) < 2:
        return 0.0
    head = c[arc <= min(tangent_m, arc[-1]) + 1e-9]
    tail = c[arc >= max(arc[-1] - tangent_m, 0.0) - 1e-9]
    head = head if len(head) >= 2 else c[:2]
    tail = tail if len(tail) >= 2 else c[-2:]
    return float(np.degrees(wrap(fit_heading(tail) - fit_heading(head))))


def global_turn_angle(graph: LaneGraph, before: int, after: int) -> float:
    """Signed heading change between the chords of the whole lanelets before and after a turn [deg]."""
    return float(np.degrees(wrap(fit_heading(graph.centers[after]) - fit_heading(graph.centers[before]))))


#: slower than this over a second the ego stands still: localisation jitter is no distance driven [m/s]
STILL_MPS = 0.5


def driven_distance(x: np.ndarray, y: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """Distance driven from the session start at each state [m]: the global frame of actions.

    With the states' times ``t``, a step between two states that both stand still (moving slower than
    :data:`STILL_MPS` over the second around them) drives nothing, so waiting at a stop line neither
    starts nor breaks a manoeuvre: everything downstream is decided in driven distance.
    """
    step = np.nan_to_num(np.hypot(np.diff(x), np.diff(y)))
    if t is not None and len(t) > 2:
        i = np.arange(len(t))
        lo = np.minimum(np.searchsorted(t, t - 0.5), np.maximum(i - 1, 0))
        hi = np.maximum(np.searchsorted(t, t + 0.5, side="right") - 1, np.minimum(i + 1, len(t) - 1))
        gap = np.hypot(x[hi] - x[lo], y[hi] - y[lo])
        standing = np.nan_to_num(gap, nan=np.inf) < STILL_MPS * np.maximum(t[hi] - t[lo], 1e-9)
        step = np.where(standing[1:] & standing[:-1], 0.0, step)
    return np.concatenate([[0.0], np.cumsum(step)])


def locate(line: np.ndarray, e: np.ndarray, point: np.ndarray) -> float:
    """Where a polyline (N, 2), at distances ``e`` along it, passes closest to ``point`` (its distance)."""
    a, seg = line[:-1], np.diff(line, axis=0)
    n2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)
    u = np.clip(np.einsum("ij,ij->i", point - a, seg) / n2, 0.0, 1.0)
    gap = point - a - u[:, None] * seg
    k = int(np.argmin(np.einsum("ij,ij->i", gap, gap)))
    return float(e[k] + u[k] * (e[k + 1] - e[k]))


def lane_change_position(
    graph: LaneGraph, x: np.ndarray, y: np.ndarray, d: np.ndarray, pos: float, a: int, b: int, reach_m: float
) -> float:
    """Where the ego crosses from lane ``a`` into ``b``: equidistant from both centre lines [global m].

    On the full-rate states within ``reach_m`` of ``pos``, the crossing of ``d_a = d_b`` nearest ``pos``,
    interpolated between states (the boundary between two lanes of equal width); ``pos`` if none.
    """
    lo, hi = np.searchsorted(d, [pos - reach_m, pos + reach_m])
    lo, hi = max(int(lo) - 1, 0), min(int(hi), len(d) - 1)
    sel = np.arange(lo, hi + 1)
    sel = sel[np.isfinite(x[sel]) & np.isfinite(y[sel])]
    if len(sel) < 2:
        return pos
    pts = shapely.points(np.column_stack([x[sel], y[sel]]))
    f = shapely.distance(graph.lines[a], pts) - shapely.distance(graph.lines[b], pts)  # > 0: on b's side
    s = d[sel]
    k = np.flatnonzero((f[:-1] <= 0) & (f[1:] > 0))
    if not len(k):
        return pos
    cross = s[k] + (-f[k]) / (f[k + 1] - f[k]) * (s[k + 1] - s[k])
    return float(cross[np.argmin(np.abs(cross - pos))])


def subsample(d: np.ndarray, lo: int, hi: int, spacing: float) -> np.ndarray:
    """State indices in [lo, hi] at least ``spacing`` metres apart (first and last kept)."""
    if hi - lo < 2:
        return np.arange(lo, hi + 1)
    keep = np.searchsorted(d[lo : hi + 1], np.arange(d[lo], d[hi], spacing)) + lo
    keep = np.concatenate([keep[keep < hi], [hi]])
    return keep[np.concatenate([[True], np.diff(keep) > 0])]
