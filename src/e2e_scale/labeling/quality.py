"""Label quality and statistics: turn-angle alignment (local against global), a map-free heading-change
check of the labels, and the appendix's histograms."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from e2e_scale.labeling.geometry import global_turn_angle
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.params import ACTIONS, TURN


def turn_alignment(graph: LaneGraph, turns: pd.DataFrame, tolerance_deg: float) -> pd.DataFrame:
    """Each voted turn's local angle (tangents at the turn lanelet's ends) against its global angle
    (chords of the whole lanelets before and after it); they match within ``tolerance_deg``."""
    rows = []
    for t in turns.itertuples(index=False):
        after = int(t.after) if int(t.after) >= 0 else int(t.lane)
        glob = global_turn_angle(graph, int(t.from_lane), after)
        rows.append(
            {
                "position_m": float(t.position_m),
                "local_deg": float(t.angle_deg),
                "global_deg": glob,
                "difference_deg": abs(float(t.angle_deg) - glob),
                "match": abs(float(t.angle_deg) - glob) <= tolerance_deg,
                "from_lane": graph.ids[int(t.from_lane)],
                "turn_lane": graph.ids[int(t.lane)],
                "after_lane": graph.ids[after],
            }
        )
    return pd.DataFrame(
        rows,
        columns=[
            "position_m",
            "local_deg",
            "global_deg",
            "difference_deg",
            "match",
            "from_lane",
            "turn_lane",
            "after_lane",
        ],
    )


HEADING_COLUMNS = [
    "session_id",
    "states_labelled",
    "heading_events",
    "events_labelled_turn",
    "events_lane_keep",
    "turns",
    "turns_small_change",
    "states_disagreeing",
]


def heading_check(
    table: pd.DataFrame,
    d: np.ndarray,
    heading: np.ndarray,
    window_m: float,
    large_deg: float,
    small_deg: float,
) -> dict:
    """The labels of one session against a map-free detector: where the ego's heading changes by at least
    ``large_deg`` within ``window_m`` of driving (a heading event) some labelled state should see a turn
    ahead; a labelled turn should change the heading by at least ``small_deg`` over ``window_m`` from its
    place. A missed junction turn (every state before it ``lane_keep``) shows as an event labelled lane keep.

    ``table``: label_session's rows (``driven_m``, ``horizon_m``, ``status``, ``action``,
    ``action_distance_m``); ``d``, ``heading``: every state's driven distance [m] and heading [rad].
    Events on road bends (no fork, no junction) are lane keeping by definition and show here too: the table
    is a list of places to look at, not an error count.
    """
    done = table[table["status"] == "labelled"]
    out = dict.fromkeys(HEADING_COLUMNS[1:], 0)
    out["states_labelled"] = len(done)
    ok = np.isfinite(heading)
    if len(d) < 2 or ok.sum() < 2 or d[-1] < window_m or not len(done):
        return out
    grid = np.arange(0.0, d[-1] + 1e-9, 1.0)
    hu = np.interp(grid, d[ok], np.unwrap(heading[ok]))
    w = int(window_m)
    change = np.degrees(hu[w:] - hu[:-w])  # heading change over the next window_m from each metre
    big = np.abs(change) >= large_deg
    edges = np.flatnonzero(np.diff(np.concatenate([[0], big.astype(int), [0]])))
    events = list(zip(edges[::2].tolist(), (edges[1::2] - 1 + w).tolist(), strict=True))
    lo = done["driven_m"].to_numpy(float)
    hi = lo + np.nan_to_num(done["horizon_m"].to_numpy(float))
    act = done["action"].to_numpy(object)
    where = lo + done["action_distance_m"].to_numpy(float)
    turn = act == TURN
    disagree = np.zeros(len(done), bool)
    for a, b in events:
        seen = (lo <= a) & (hi >= a)  # states whose horizon reaches the start of the heading change
        if not seen.any():
            continue
        out["heading_events"] += 1
        if (turn & (where >= a - window_m) & (where <= b)).any():
            out["events_labelled_turn"] += 1
        else:
            out["events_lane_keep"] += 1
            disagree |= seen & (act == "lane_keep")
    places = np.unique(np.round(where[turn], 0))
    out["turns"] = len(places)
    for x in places:
        k = int(np.clip(x, 0, len(grid) - 1))
        span = hu[max(k - 5, 0) : min(k + w, len(hu) - 1) + 1]
        if np.degrees(span.max() - span.min()) < small_deg:
            out["turns_small_change"] += 1
            disagree |= turn & (np.abs(where - x) <= 1.0)
    out["states_disagreeing"] = int(disagree.sum())
    return out


def alignment_by_bin(quality: pd.DataFrame, bin_deg: float) -> pd.DataFrame:
    """Share of turns whose local and global angles match, by |local angle| bin (the appendix figure)."""
    if quality.empty:
        return pd.DataFrame(columns=["bin_lo_deg", "bin_hi_deg", "turns", "matched", "match_rate"])
    lo = np.floor(quality["local_deg"].abs() / bin_deg) * bin_deg
    g = quality.assign(bin_lo_deg=lo).groupby("bin_lo_deg")["match"].agg(["size", "sum"]).reset_index()
    return pd.DataFrame(
        {
            "bin_lo_deg": g["bin_lo_deg"],
            "bin_hi_deg": g["bin_lo_deg"] + bin_deg,
            "turns": g["size"].astype(int),
            "matched": g["sum"].astype(int),
            "match_rate": g["sum"] / g["size"],
        }
    )


def histogram(values: np.ndarray, width: float, unit: str) -> pd.DataFrame:
    """Counts and shares in bins of ``width`` starting at 0."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if not len(values):
        return pd.DataFrame(columns=[f"bin_lo_{unit}", f"bin_hi_{unit}", "count", "share"])
    edges = np.arange(0.0, np.floor(values.max() / width) * width + 2 * width, width)
    counts, _ = np.histogram(values, edges)
    return pd.DataFrame(
        {
            f"bin_lo_{unit}": edges[:-1],
            f"bin_hi_{unit}": edges[1:],
            "count": counts,
            "share": counts / len(values),
        }
    )


class StreamHistogram:
    """:func:`histogram` of values that arrive in chunks, bin for bin the same (``np.arange`` edges are
    ``i * width`` whatever their count, so a chunk's bins are a prefix of the whole table's)."""

    def __init__(self, width: float) -> None:
        self.width = width
        self.counts = np.zeros(0, np.int64)
        self.n = 0
        self.max = -np.inf

    def add(self, values: np.ndarray) -> None:
        values = np.asarray(values, float)
        values = values[np.isfinite(values)]
        if not len(values):
            return
        top = values.max()
        edges = np.arange(0.0, np.floor(top / self.width) * self.width + 2 * self.width, self.width)
        idx = np.searchsorted(edges, values, side="right") - 1
        idx = idx[idx >= 0]  # below the first edge: outside every bin, as np.histogram counts it
        counts = np.bincount(idx, minlength=len(self.counts))
        counts[: len(self.counts)] += self.counts
        self.counts, self.n, self.max = counts, self.n + len(values), max(self.max, top)

    def table(self, unit: str) -> pd.DataFrame:
        if not self.n:
            return histogram(np.zeros(0), self.width, unit)
        w = self.width
        edges = np.arange(0.0, np.floor(self.max / w) * w + 2 * w, w)
        bins = len(edges) - 1
        counts = np.zeros(bins, np.int64)
        counts[: min(bins, len(self.counts))] = self.counts[:bins]
        counts[-1] += self.counts[bins:].sum()  # a value on the last edge: np.histogram's closed last bin
        lo, hi = f"bin_lo_{unit}", f"bin_hi_{unit}"
        return pd.DataFrame({lo: edges[:-1], hi: edges[1:], "count": counts, "share": counts / self.n})


def action_mix(labels: pd.DataFrame, column: str = "action") -> dict[str, float]:
    """Share of labelled frames per action (``column``: ``action_any_fork`` for every fork a turn)."""
    done = labels[labels["status"] == "labelled"]
    n = max(len(done), 1)
    return {a: round(float((done[column] == a).sum() / n), 4) for a in ACTIONS}


def bar_figure(table: pd.DataFrame, x: str, y: str, xlabel: str, title: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 3))
    if len(table):
        width = float(table.iloc[0][x.replace("lo", "hi")] - table.iloc[0][x]) if len(table) else 1.0
        ax.bar(table[x], table[y], width=width * 0.9, align="edge", color="tab:blue")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(y.replace("_", " "))
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


__all__ = [
    "TURN",
    "action_mix",
    "alignment_by_bin",
    "bar_figure",
    "heading_check",
    "histogram",
    "turn_alignment",
]
