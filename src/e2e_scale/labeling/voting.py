"""Majority vote of the snapshots' detections in the session's global frame: one action per location."""

from __future__ import annotations

import itertools
import statistics

import numpy as np

from e2e_scale.labeling.detect import Snapshots
from e2e_scale.labeling.params import LabelParams

VOTE_COLUMNS = {
    "action": object,
    "position_m": float,
    "angle_deg": float,
    "votes": np.int64,
    "voters": np.int64,
    "from_lane": np.int64,
    "lane": np.int64,
    "after": np.int64,
}


def vote(detections: list[dict], snaps: Snapshots, p: LabelParams) -> list[dict]:
    """One action per location: detections of the same action into the same lane within
    ``vote_radius_m`` of each other are one location; more than ``vote_share`` of the matched snapshots
    whose core holds it must report it (two readings of one place cannot both pass, and two turns of a
    roundabout a few metres apart stay two)."""
    if not detections:
        return []
    matched = snaps.reason == ""
    core_lo, core_hi = snaps.core_lo[matched], snaps.core_hi[matched]
    by_kind: dict[tuple, list[dict]] = {}
    for r in detections:
        by_kind.setdefault((r["action"], r["from_lane"], r["lane"]), []).append(r)
    rows = []
    for group_all in by_kind.values():
        group_all.sort(key=lambda r: r["position_m"])
        clusters, cur = [], [group_all[0]]
        for a, b in itertools.pairwise(group_all):
            if b["position_m"] - a["position_m"] > p.vote_radius_m:
                clusters.append(cur)
                cur = []
            cur.append(b)
        clusters.append(cur)
        for g in clusters:
            votes = len({r["snapshot"] for r in g})
            where = float(statistics.median([r["position_m"] for r in g]))
            voters = int(((core_lo <= where) & (core_hi >= where)).sum())
            if votes <= p.vote_share * max(voters, 1):
                continue
            first = min(g, key=lambda r: abs(r["position_m"] - where))
            rows.append(
                {
                    "action": g[0]["action"],
                    "position_m": where,
                    "angle_deg": float(statistics.median([r["angle_deg"] for r in g])),
                    "votes": votes,
                    "voters": voters,
                    "from_lane": int(first["from_lane"]),
                    "lane": int(first["lane"]),
                    "after": int(first["after"]),
                }
            )
    return rows
