"""What the defects cost: which sessions are quarantined, and why."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import pandas as pd

from e2e_scale.logs.checks.defects import STRUCTURAL_CHECKS, Defect


def quarantine(
    defects: Sequence[Defect],
    session_ids: Sequence[str],
    session_maps: Mapping[str, set[str]],
) -> pd.DataFrame:
    """session_id, status (``ok``/``quarantined``) and reason for every listed session, in table order.

    ``session_maps``: session -> the maps it refers to (sessions.map_id and its ego states' map_id).
    """
    per_session: dict[str, dict[str, int]] = {}
    per_map: dict[str, dict[str, int]] = {}
    known = set(session_ids)
    for d in defects:
        if d.check in STRUCTURAL_CHECKS:
            continue
        if d.session_id is not None:
            if d.session_id in known:
                bucket = per_session.setdefault(d.session_id, {})
                bucket[d.check] = bucket.get(d.check, 0) + 1
        elif d.map_id is not None:
            bucket = per_map.setdefault(d.map_id, {})
            bucket[d.check] = bucket.get(d.check, 0) + 1
    ids = list(dict.fromkeys(session_ids))
    status, reason = [], []
    for s in ids:
        parts = [f"{c} x{n}" for c, n in sorted(per_session.get(s, {}).items())]
        for m in sorted(session_maps.get(s, set())):
            if m in per_map:
                parts.append(f"map '{m}': " + ", ".join(f"{c} x{n}" for c, n in sorted(per_map[m].items())))
        status.append("quarantined" if parts else "ok")
        reason.append("; ".join(parts))
    return pd.DataFrame({"session_id": pd.Series(ids, dtype=object), "status": status, "reason": reason})
