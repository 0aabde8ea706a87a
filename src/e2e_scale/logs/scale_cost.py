"""What the data stages cost at a size nobody ran: power laws fitted to measured sizes, projected.

``benchmarks/scale.py`` measures wall, CPU time and peak RSS of every data stage at a few world sizes.
Each figure is fitted as ``a + b * hours`` (non-negative least squares: a fixed part, start-up and maps,
plus a part per hour, which a power law fitted over start-up-dominated small sizes would underestimate)
and evaluated at the projected size; the growth exponent (log-log slope, what the benchmark prints) is
reported beside it. Wall time on a node is the projected CPU time over
the cores a stage can use: the per-session stages (generate, validate, label) spread sessions over
worker processes, the others run in one process. Peak RSS is per process (the benchmark's ``ru_maxrss``);
a node running ``cores`` workers holds up to that many of them for the per-session stages.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

#: stages whose work is spread over worker processes by session (``<stage>.workers``)
PER_SESSION = ("generate", "validate", "label")

#: the data stages holding whole tables in memory, on a 2-core machine (pose-dense demo worlds:
#: ``profile=demo world.hours=H camera.stride=6000``): hours, stage, wall [s], peak RSS [GB]. CPU time
#: is not in it; :func:`documented_rows` takes 2 cores busy for the whole wall time (an upper bound).
DOCUMENTED = (
    (10, "generate", 151, 1.1),
    (100, "generate", 245, 2.6),
    (400, "generate", 390, 7.6),
    (10, "validate", 69, 1.1),
    (100, "validate", 82, 1.7),
    (400, "validate", 79, 2.7),
    (10, "split", 16, 0.43),
    (100, "split", 32, 1.76),
    (400, "split", 85, 6.3),
    (10, "label", 87, 1.06),
    (100, "label", 94, 1.73),
    (400, "label", 127, 4.1),
    (10, "make-splits", 7, 0.43),
    (100, "make-splits", 18, 1.6),
    (400, "make-splits", 52, 5.6),
)
DOCUMENTED_SOURCE = "the whole-table data stages (10/100/400 h, 2 cores; CPU = 2 x wall)"


#: ``benchmarks/scale.py`` tables of the bounded-memory data stages (10, 100 and 1,000 h, merged), shipped
#: so ``e2e-scale plan`` projects from what the code does now; rebuild it with
#: ``benchmarks/scale.py --tables A.json B.json ... --merge-to src/e2e_scale/logs/scale_measured.json``
MEASURED_TABLE = Path(__file__).with_name("scale_measured.json")


def measured_rows() -> tuple[pd.DataFrame, str]:
    """The shipped measurement (:data:`MEASURED_TABLE`) as rows, and where they came from."""
    return read_scale_table(MEASURED_TABLE)


def documented_rows() -> pd.DataFrame:
    """:data:`DOCUMENTED` as measured rows (hours, stage, wall_s, cpu_s, peak_rss_gb)."""
    df = pd.DataFrame(DOCUMENTED, columns=["hours", "stage", "wall_s", "peak_rss_gb"])
    return df.assign(cpu_s=2.0 * df["wall_s"])


def read_scale_table(path: Path) -> tuple[pd.DataFrame, str]:
    """The successful rows of a ``benchmarks/scale.py --out`` file, and a line saying where they came from."""
    data = json.loads(Path(path).read_text())
    rows = pd.DataFrame(data["rows"])
    rows = rows[rows["rc"] == 0]
    sizes = ", ".join(f"{h:g}" for h in sorted(rows["hours"].unique()))
    machine = data.get("machine", "?")
    if "note" in data:  # the shipped table says what it is
        return rows, f"the shipped measurement {data['note']} ({sizes} h on {machine})"
    return rows, f"measured by benchmarks/scale.py ({path}: {sizes} h on {machine})"


def power_law(hours: Sequence[float], values: Sequence[float]) -> tuple[float, float]:
    """(c, k) of ``values ~ c * hours**k``; k = 1 (proportional) from a single size."""
    h, v = np.asarray(hours, float), np.asarray(values, float)
    ok = (h > 0) & (v > 0)
    h, v = h[ok], v[ok]
    if len(np.unique(h)) < 2:
        return (float(v.mean() / h.mean()) if len(v) else 0.0), 1.0
    k, logc = np.polyfit(np.log(h), np.log(v), 1)
    return float(np.exp(logc)), float(k)


def affine(hours: Sequence[float], values: Sequence[float]) -> tuple[float, float]:
    """(a, b) >= 0 of ``values ~ a + b * hours`` (least squares); from one size, all of it per hour."""
    from scipy.optimize import nnls

    h, v = np.asarray(hours, float), np.asarray(values, float)
    if len(np.unique(h)) < 2:
        return 0.0, float(v.mean() / h.mean()) if len(v) else 0.0
    (a, b), _ = nnls(np.stack([np.ones_like(h), h], axis=1), v)
    return float(a), float(b)


def project(rows: pd.DataFrame, hours: float, cores: int) -> pd.DataFrame:
    """Per stage: growth exponents, and CPU hours, wall hours on ``cores`` and peak RSS at ``hours``."""
    out = []
    for stage, g in rows.groupby("stage", sort=False):
        _, k_cpu = power_law(g["hours"], g["cpu_s"])
        _, k_rss = power_law(g["hours"], g["peak_rss_gb"])
        a_cpu, b_cpu = affine(g["hours"], g["cpu_s"])
        a_rss, b_rss = affine(g["hours"], g["peak_rss_gb"])
        cpu_s = a_cpu + b_cpu * hours
        used = cores if stage in PER_SESSION else 1
        out.append(
            {
                "stage": stage,
                "measured_hours": ",".join(f"{h:g}" for h in sorted(g["hours"].unique())),
                "exponent_cpu": round(k_cpu, 3),
                "exponent_rss": round(k_rss, 3),
                "cpu_s_per_hour": round(b_cpu, 3),
                "cpu_hours": cpu_s / 3600.0,
                "cores_used": used,
                "wall_hours": cpu_s / used / 3600.0,
                "peak_rss_gb_per_process": a_rss + b_rss * hours,
            }
        )
    return pd.DataFrame(out)
