"""Each labelled frame's lane sequence: the ids (with their separators) of the lanes its snapshot matched
over the frame's future path.

A frame takes the lanes of one snapshot (see :func:`e2e_scale.labeling.actions.label_session`): of a
stretch's lane sequence, the entries the ego drives on within both the snapshot's span and the frame's
future; of a snapshot matched on its own, its pieces there. Frames are many and their strings few, so the
entries are found for all frames of a stretch at once and each distinct string is built once.
"""

from __future__ import annotations

import numpy as np

from e2e_scale.labeling.detect import SEPARATOR, Snapshot, Snapshots
from e2e_scale.labeling.graph import LaneGraph
from e2e_scale.labeling.segments import LanePath


def frame_sequences(
    graph: LaneGraph, snaps: Snapshots, best: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Per frame, snapshot ``best``'s matched lanes over the frame's future [lo, hi] (global m)."""
    out = np.empty(len(best), dtype=object)
    group = np.where(snaps.stretch[best] >= 0, snaps.stretch[best], -1 - best)  # a stretch, or an own match
    order = np.argsort(group, kind="stable")
    for sel in np.split(order, np.flatnonzero(np.diff(group[order])) + 1):
        if not len(sel):
            continue
        k = int(best[sel[0]])
        if snaps.stretch[k] >= 0:
            lp, e = snaps.stretches[snaps.stretch[k]]
            out[sel] = stretch_sequences(graph, lp, e, snaps.span[best[sel]], lo[sel], hi[sel])
        else:
            out[sel] = own_sequences(snaps.own.get(k, Snapshot()), lo[sel], hi[sel])
    return out


def stretch_sequences(
    graph: LaneGraph, lp: LanePath, e: np.ndarray, span: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Frames on one stretch: their snapshot's points ``span`` (F, 2) in the sequence, their futures.

    A frame holds the entries, among those of its snapshot's first to last point, that have points of
    their own and whose points within the span reach into [lo, hi]; it is named from the first held
    entry to the last (its snapshot's first entry where none is held)."""
    i0, i1 = span[:, 0], span[:, 1]
    j0, j1 = lp.entry[i0], lp.entry[i1]
    first, last = np.asarray(lp.first), np.asarray(lp.last)
    step = np.arange(max(int((j1 - j0).max(initial=0)), 0) + 1)
    j = np.minimum(j0[:, None] + step, np.maximum(j1, j0)[:, None])
    f, la = first[j], last[j]
    held = (
        (step <= (j1 - j0)[:, None])
        & (f >= 0)
        & (e[np.minimum(la, i1[:, None])] >= lo[:, None])
        & (e[np.maximum(f, i0[:, None])] <= hi[:, None])
    )
    some = held.any(axis=1)
    h0 = np.where(some, j0 + np.argmax(held, axis=1), j0)
    h1 = np.where(some, j0 + len(step) - 1 - np.argmax(held[:, ::-1], axis=1), j0)
    pairs, at = np.unique(h0 * len(first) + h1, return_inverse=True)
    names = [_entries_string(graph, lp, int(c) // len(first), int(c) % len(first)) for c in pairs]
    return np.array(names, dtype=object)[at.reshape(-1)]


def _entries_string(graph: LaneGraph, lp: LanePath, j0: int, j1: int) -> str:
    """Entries j0..j1 of a stretch's lane sequence as ids with their separators."""
    parts = [graph.ids[lp.lanes[j0]]]
    parts += [SEPARATOR[lp.kinds[j]] + graph.ids[lp.lanes[j]] for j in range(j0 + 1, j1 + 1)]
    return "".join(parts)


def own_sequences(snap: Snapshot, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    """Frames of a snapshot matched on its own: its sequence from the first to the last of its pieces
    (lane id, global from, global to) that meet [lo, hi] (the whole sequence where none does)."""
    pieces = snap.pieces or []
    if not pieces:
        return [snap.sequence] * len(lo)
    ends = np.array([(a, b) for _lid, a, b in pieces], float)
    meets = (ends[None, :, 1] >= lo[:, None]) & (ends[None, :, 0] <= hi[:, None])
    some = meets.any(axis=1).tolist()
    h0 = np.argmax(meets, axis=1).tolist()
    h1 = (len(pieces) - 1 - np.argmax(meets[:, ::-1], axis=1)).tolist()
    memo = {
        pair: _trim(snap.sequence, [pieces[pair[0]][0], pieces[pair[1]][0]])
        for pair, s in zip(zip(h0, h1, strict=True), some, strict=True)
        if s
    }
    return [
        memo[pair] if s else snap.sequence for pair, s in zip(zip(h0, h1, strict=True), some, strict=True)
    ]


def _trim(sequence: str, lanes: list[str]) -> str:
    """The part of a snapshot's sequence string from the first to the last of ``lanes``."""
    i = sequence.find(lanes[0])
    j = sequence.rfind(lanes[-1])
    if i < 0 or j < 0:
        return sequence
    start = max(i - 1, 0) if i > 0 else 0
    return sequence[start : j + len(lanes[-1])].lstrip("/<>")
