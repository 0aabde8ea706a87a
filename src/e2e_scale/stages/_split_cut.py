"""``split.cut_giant`` inside the split stage: the busiest cells of the largest cluster dropped
(``geo.cut`` decides which), the hours inside them taken out of the pool, and the report's lines on it."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from e2e_scale.logs import io

log = logging.getLogger(__name__)


def cut_giant_pool(source, sessions, code, per, inc, cell_code, uniques, links, s):
    """``split.cut_giant``: drop the busiest cells of the largest cluster (``geo.cut``), take the states
    inside them out of the sessions' hours and ODD hours (``per``, in place) and the incidences; the
    incidences kept, the summary and the dropped states (session_id, start, end, hours)."""
    from dataclasses import replace

    from e2e_scale.geo import cut, odd

    found = cut.cut_giant(
        inc.session,
        cell_code,
        per.hours,
        len(uniques),
        float(s.ratios["train"]),
        links,
        float(s.cut_max_loss),
    )
    dropped_ids = uniques[found.dropped]
    n = len(sessions)
    loss = cut.Loss(np.zeros(n), np.zeros_like(per.odd))
    for ego in io.session_chunks(source, "ego_states.parquet", odd.EGO_COLUMNS, sessions=code):
        ego = ego.assign(code=code.get_indexer(ego["session_id"]))
        ego = ego.sort_values(["code", "state_index"], kind="stable").reset_index(drop=True)
        loss.add_chunk(ego, sessions, n, dropped_ids, int(s.resolution), int(s.workers))
    total = float(per.hours.sum())
    per.hours = np.clip(per.hours - loss.hours, 0.0, None)
    per.odd = np.clip(per.odd - loss.odd, 0.0, None)
    keep = ~np.isin(inc.cell, dropped_ids)
    runs = np.concatenate(loss.runs) if loss.runs else np.zeros((0, 3), np.int64)
    dropped = pd.DataFrame(
        {
            "session_id": sessions["session_id"].to_numpy()[runs[:, 0]],
            "start": runs[:, 1],
            "end": runs[:, 2],
        }
    )
    lost = float(loss.hours.sum())
    summary = {
        "cells_dropped": len(dropped_ids),
        "hours_lost": round(lost, 4),
        "share_lost": round(lost / total, 4) if total else 0.0,
        "sessions_touched": int((loss.hours > 0).sum()),
        "rounds": found.rounds,
        "fits": found.fits,
        "largest_share_before": round(found.largest_share_before, 4),
        "largest_share_after_estimated": round(found.largest_share_after, 4),
        "max_loss": float(s.cut_max_loss),
    }
    line = (
        f"split.cut_giant: dropped the states inside {len(dropped_ids)} cell(s) of the largest cluster "
        f"({found.rounds} round(s)): {lost:.4g} h lost ({summary['share_lost']:.2%} of {total:.4g} h, "
        f"{summary['sessions_touched']} session(s)); largest cluster {found.largest_share_before:.2%} -> "
        f"{found.largest_share_after:.2%} of the hours kept"
    )
    if found.fits:
        log.info("%s", line)
    else:
        log.warning(
            "%s; it still outgrows the train share within split.cut_max_loss=%g", line, s.cut_max_loss
        )
    return replace(inc, session=inc.session[keep], cell=inc.cell[keep]), summary, dropped


def report_lines(cut: dict | None) -> list[str]:
    """The report's lines on ``split.cut_giant``."""
    if not cut:
        return []
    return [
        f"**Giant cluster cut (split.cut_giant=true):** the states inside the {cut['cells_dropped']} busiest "
        f"cell(s) of the largest cluster are in no split ({cut['rounds']} round(s)): **{cut['hours_lost']} h "
        f"lost** ({cut['share_lost']:.2%} of the hours, {cut['sessions_touched']} session(s) touched); the "
        f"largest cluster went from {cut['largest_share_before']:.2%} to "
        f"{cut['largest_share_after_estimated']:.2%} of the hours kept"
        + ("" if cut["fits"] else f", still above the train share within cut_max_loss={cut['max_loss']}")
        + ". The dropped states are listed in `dropped_states.parquet`; the audit checks the cells kept.",
        "",
    ]
