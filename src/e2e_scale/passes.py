"""Item-wise work over many small arrays (a map's lanes and polylines), done in passes of a bounded size.

One numpy call per item is slow for a city's thousands of lanes; one call over all of them builds
temporaries of millions of values, whose first touch costs page faults, which on a machine with dear page
faults cost more than the per-item calls they save. A pass over a run of items of a bounded number of values
in all (the caller's limit: ~32 k points for maps) is both few calls and small, reused memory
(labeling/graph.py, logs/mapcodec.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence


def point_groups(counts: Sequence[int], limit: int) -> list[slice]:
    """Consecutive runs of items with at most ``limit`` values (points, bytes) in all; an item larger than
    that is a run alone."""
    groups, start, total = [], 0, 0
    for i, n in enumerate(counts):
        if total and total + n > limit:
            groups.append(slice(start, i))
            start, total = i, 0
        total += int(n)
    if start < len(counts):
        groups.append(slice(start, len(counts)))
    return groups


def in_passes(fn: Callable[..., list], *columns: list, limit: int) -> list:
    """``fn(*columns)`` of item-wise lists, run over :func:`point_groups` of the first column's lengths."""
    out: list = []
    for group in point_groups([len(p) for p in columns[0]], limit):
        out += fn(*(c[group] for c in columns))
    return out
