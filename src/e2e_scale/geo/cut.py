"""Cutting a giant geofence cluster at its busiest cells (``split.cut_giant``): a single city's fleet.

Sessions that share an H3 cell are in one cluster (:mod:`e2e_scale.geo.clusters`), so a fleet that drives
one city is one cluster, and no leak-free split can give val and test any hours (paper §3.1: a cluster
never straddles two splits). The paper's pool spans many cities, ours may not: :func:`cut_giant` gives up
the states inside the cells that join the most sessions of the largest cluster (a downtown crossing, a
depot, a station rank), a few at a time, until the largest cluster holds no more than the train share of
the hours that remain. The dropped cells then belong to no split, so the geographic no-leak rule (no cell
visited by two splits) holds on what is kept; the hours inside them are lost and stated. A session stays
whole: its states inside the dropped cells leave the split, the rest of it stays in one cluster (a
session that alone crosses the city keeps its cells joined, and the cut gives up beyond ``max_loss``).

The search works on the session-cell incidences alone (an incidence's hours estimated as its session's
hours shared evenly among the session's cells); the hours the states inside the dropped cells really
held are counted after it, from the states (:func:`states_in_cells`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from e2e_scale.geo.clusters import session_clusters

#: cells dropped per round: this share of the giant cluster's cells (at least one) [fraction]
STEP_SHARE = 0.01


@dataclass(frozen=True)
class Cut:
    """The cells to drop (codes), whether the largest cluster then fits the train share, and the trail."""

    dropped: np.ndarray  # cell codes, in the order they were dropped
    fits: bool  # the largest cluster holds at most the train share of the hours kept (estimated)
    rounds: int
    estimated_lost_hours: float  # from the incidences' even shares of their sessions' hours [h]
    largest_share_before: float  # [fraction of the hours]
    largest_share_after: float  # [fraction of the hours kept]
    trail: list[dict] = field(default_factory=list)  # per round: cells dropped, largest share, lost share


def cut_giant(
    session: np.ndarray,
    cell_code: np.ndarray,
    session_hours: np.ndarray,
    n_cells: int,
    train_share: float,
    links: tuple[np.ndarray, np.ndarray] | None = None,
    max_loss: float = 0.25,
    step_share: float = STEP_SHARE,
) -> Cut:
    """Cells of the largest cluster to drop, busiest first (the most sessions, then the most hours, then
    the lowest code: deterministic), ``step_share`` of its cells a round, until the largest cluster holds
    at most ``train_share`` of the hours kept, or the hours lost would pass ``max_loss`` of them all
    (then ``fits`` is False). ``session``/``cell_code``: the incidences (one per session and cell);
    ``links``: ring links between cell codes (``split.buffer_rings``), dropped with their cells."""
    session = np.asarray(session, dtype=np.int64)
    cell_code = np.asarray(cell_code, dtype=np.int64)
    hours = np.asarray(session_hours, dtype=float)
    n_sessions = len(hours)
    total = float(hours.sum())
    per_session_cells = np.bincount(session, minlength=n_sessions)
    inc_hours = hours[session] / np.maximum(per_session_cells[session], 1)
    dropped = np.zeros(n_cells, dtype=bool)
    order: list[int] = []
    trail: list[dict] = []
    before = None
    lost = 0.0
    rounds = 0
    while True:
        keep = ~dropped[cell_code]
        kept_links = None
        if links is not None and len(links[0]):
            ok = ~dropped[links[0]] & ~dropped[links[1]]
            kept_links = (links[0][ok], links[1][ok])
        label = session_clusters(session[keep], cell_code[keep], n_sessions, n_cells, kept_links)
        lost_per_session = np.bincount(session[~keep], weights=inc_hours[~keep], minlength=n_sessions)
        kept_hours = hours - lost_per_session
        cluster_hours = np.bincount(label, weights=kept_hours)
        giant = int(np.argmax(cluster_hours))
        kept_total = total - lost
        share = float(cluster_hours[giant] / kept_total) if kept_total > 0 else 0.0
        if before is None:
            before = share
        trail.append(
            {
                "round": rounds,
                "cells_dropped": int(dropped.sum()),
                "largest_share": round(share, 4),
                "lost_share": round(lost / total, 4) if total else 0.0,
            }
        )
        if share <= train_share:
            return Cut(np.array(order, np.int64), True, rounds, lost, before, share, trail)
        in_giant = keep & (label[session] == giant)
        cells, sessions_per_cell = np.unique(cell_code[in_giant], return_counts=True)
        cell_hours = np.bincount(cell_code[in_giant], weights=inc_hours[in_giant], minlength=n_cells)[cells]
        rank = np.lexsort((cells, -cell_hours, -sessions_per_cell))
        take = cells[rank[: max(1, int(np.ceil(step_share * len(cells))))]]
        step_lost = float(inc_hours[np.isin(cell_code, take) & keep].sum())
        if not len(take) or lost + step_lost > max_loss * total:
            return Cut(np.array(order, np.int64), False, rounds, lost, before, share, trail)
        dropped[take] = True
        order.extend(int(c) for c in take)
        lost += step_lost
        rounds += 1


def states_in_cells(cells_of_states: np.ndarray, dropped_ids: np.ndarray) -> np.ndarray:
    """Which states lie inside a dropped cell (H3 ids of the states at the split's resolution)."""
    return np.isin(np.asarray(cells_of_states, dtype=np.uint64), np.asarray(dropped_ids, dtype=np.uint64))


def state_runs(session_code: np.ndarray, state_index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Runs of consecutive masked states of one session: rows (session code, first state, one past the
    last), from states sorted by session and state index."""
    idx = np.flatnonzero(mask)
    if not len(idx):
        return np.zeros((0, 3), dtype=np.int64)
    s, k = np.asarray(session_code)[idx], np.asarray(state_index, dtype=np.int64)[idx]
    new = np.r_[True, (s[1:] != s[:-1]) | (k[1:] != k[:-1] + 1)]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(idx)] - 1
    return np.column_stack([s[starts], k[starts], k[ends] + 1]).astype(np.int64)


@dataclass
class Loss:
    """What the states inside the dropped cells held, per session (index = the split's session code)."""

    hours: np.ndarray  # (sessions,) [h]
    odd: np.ndarray  # (sessions, ODD columns) [h]
    runs: list[np.ndarray] = field(default_factory=list)  # state_runs of each chunk

    def add_chunk(self, ego, sessions, n: int, dropped_ids: np.ndarray, res: int, workers: int) -> None:
        """Add a chunk of whole sessions' ego states (``odd.EGO_COLUMNS`` and ``code``, sorted by code and
        state index, as the split's session pass reads them)."""
        from e2e_scale.geo import cells, odd

        sess = ego["code"].to_numpy(np.int64)
        lat, lon = ego["lat"].to_numpy(float), ego["lon"].to_numpy(float)
        finite = np.isfinite(lat) & np.isfinite(lon)
        inside = np.zeros(len(ego), dtype=bool)
        inside[finite] = states_in_cells(
            cells.latlng_to_cells_parallel(lat[finite], lon[finite], res, workers), dropped_ids
        )
        weights = odd.state_weights(sess, ego["timestamp_s"].to_numpy(float))
        self.hours += np.bincount(sess[inside], weights=weights[inside], minlength=n) / 3600.0
        if inside.any():
            codes = odd.state_category_codes(sessions, ego[inside])
            self.odd += odd.odd_hours(sess[inside], n, codes, weights[inside])
        self.runs.append(state_runs(sess, ego["state_index"].to_numpy(np.int64), inside))
