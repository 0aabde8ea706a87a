"""With and without recovery data: the same run (rung, backbone, cameras, seed) driven in closed loop twice.

The paper names DAgger-style recovery data as the way past the closed-loop plateau but could not test it;
``generate.recovery=true`` adds recovery clips to the world, and this puts the two closed-loop results of
one run side by side per scenario: MDBF with its Poisson interval (or the "no failure" lower bound),
failures, distance and the ratio of the two MDBFs (of the lower bounds where a side had no failure).
"""

from __future__ import annotations

import pandas as pd

from e2e_scale.markdown import markdown_table


def _mdbf_text(m: dict) -> str:
    if m["estimate"] is None:
        return f">= {m['lower']:.2f}"
    return f"{m['estimate']:.2f} [{m['lower']:.2f}, {m['upper']:.2f}]"


def recovery_comparison(without: dict, with_recovery: dict) -> pd.DataFrame:
    """One row per scenario both closed-loop metrics documents (``metrics.json``) drove."""
    rows = []
    for name, a in without["scenarios"].items():
        b = with_recovery["scenarios"].get(name)
        if b is None:
            continue
        va = a["estimate"] if a["estimate"] is not None else a["lower"]
        vb = b["estimate"] if b["estimate"] is not None else b["lower"]
        rows.append(
            {
                "scenario": name,
                "mdbf_km_without": _mdbf_text(a),
                "mdbf_km_with": _mdbf_text(b),
                "failures_without": int(a["failures"]),
                "failures_with": int(b["failures"]),
                "distance_km_without": round(float(a["distance_km"]), 2),
                "distance_km_with": round(float(b["distance_km"]), 2),
                "ratio": round(vb / va, 2) if va else float("nan"),
            }
        )
    return pd.DataFrame(rows)


def recovery_markdown(without: dict, with_recovery: dict) -> str:
    """The comparison as a short Markdown report (title, what was compared, the table)."""
    table = recovery_comparison(without, with_recovery)
    conf = float(without.get("confidence", 0.95))
    head = (
        f"# Closed loop with and without recovery data: {without.get('run', '?')}\n\n"
        f"Same rung ({without.get('hours', '?')} h), backbone {without.get('backbone', '?')}, "
        f"{without.get('cameras', '?')} camera(s), seed {without.get('seed', '?')}, sim "
        f"{without.get('sim', '?')}. MDBF in km with its {conf:.0%} Poisson interval; '>=' is the lower "
        "bound of a drive without failure; ratio = with / without (> 1: recovery data helped).\n\n"
    )
    return head + markdown_table(table) + "\n"
