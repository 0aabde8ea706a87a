"""The report being written: its document, the folder its figures are copied into, and cell formats."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.markdown import Doc
from e2e_scale.store import Artifact
from e2e_scale.study import Run

#: the report's own figures and the ones it copies, relative to its folder
FIGURES = "figures"


@dataclass(frozen=True)
class Commands:
    """Commands the report names (composed by the stage from the study's overrides): rebuild it, build all."""

    report: str
    pipeline: str


class Writer:
    """The document being written and the artifact folder its figures are copied into."""

    def __init__(self, out: Path, dpi: int, commands: Commands) -> None:
        self.out = out
        self.dpi = dpi
        self.commands = commands
        self.doc = Doc()
        (out / FIGURES).mkdir(parents=True, exist_ok=True)

    def copy_figure(self, art: Artifact, name: str, caption: str, prefix: str = "") -> bool:
        """Copy ``name`` of a finished artifact into figures/ and show it; False when it was not written."""
        src = art.path / name
        if not src.is_file():
            return False
        dest = f"{prefix or art.stage}-{Path(name).name}"
        shutil.copyfile(src, self.out / FIGURES / dest)
        self.doc.image(f"{FIGURES}/{dest}", caption)
        return True

    def copy_figures(self, art: Artifact, figures: Sequence[tuple[str, str]]) -> None:
        """:meth:`copy_figure` for each (name, caption) of one artifact."""
        for name, caption in figures:
            self.copy_figure(art, name, caption)

    def own_figure(self, path: Path | None, caption: str) -> None:
        """Show a figure the report drew itself under :meth:`fig_path` (nothing when it drew none)."""
        if path is not None and path.is_file():
            self.doc.image(f"{FIGURES}/{path.name}", caption)

    def fig_path(self, name: str) -> Path:
        return self.out / FIGURES / name


def summary(art: Artifact) -> dict[str, Any]:
    """The headline figures a finished artifact's manifest carries."""
    return art.manifest().get("summary", {})


def sample_runs(runs: Sequence[Run], k: int) -> list[Run]:
    """Up to k runs of the first backbone/cameras/seed: smallest, middle and largest rung."""
    if not runs or k <= 0:
        return []
    first = runs[0]
    same = sorted(
        (r for r in runs if (r.backbone, r.cameras, r.seed) == (first.backbone, first.cameras, first.seed)),
        key=lambda r: r.hours,
    )
    idx = sorted({round(i) for i in np.linspace(0, len(same) - 1, min(k, len(same)))})
    return [same[i] for i in idx]


# ---- cell formats ------------------------------------------------------------------------------------------
def num(v: Any, digits: int = 3) -> str:
    """Thousands separators at 1 and above, significant digits below; '–' for NaN."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if np.isnan(f):
        return "–"
    return f"{f:,.{digits}f}" if abs(f) >= 1 or f == 0 else f"{f:.{digits}g}"


def pct(v: Any) -> str:
    try:
        return f"{100 * float(v):.1f} %"
    except (TypeError, ValueError):
        return str(v)


def mean_sd(values: pd.Series, digits: int = 3) -> str:
    """Mean ± sample standard deviation over seeds; the value alone where there is one."""
    v = values.dropna().to_numpy(float)
    if not len(v):
        return "–"
    if len(v) == 1:
        return num(v[0], digits)
    return f"{num(v.mean(), digits)} ± {num(v.std(ddof=1), digits)}"


def mean_ci(rows: pd.DataFrame, interval: tuple[float, float] | None = None, digits: int = 3) -> str:
    """``value [lo, hi]``: one run's value with its bootstrap interval (``lo``/``hi`` columns), or the mean
    over seeds with ``interval`` (fit-laws' seeds-and-samples interval) and the seeds' ± sd."""
    v = rows["value"].dropna().to_numpy(float)
    if not len(v):
        return "–"
    if (
        len(v) == 1
        and {"lo", "hi"} <= set(rows.columns)
        and np.isfinite(rows[["lo", "hi"]].to_numpy(float)).all()
    ):
        return f"{num(v[0], digits)} [{num(rows['lo'].iloc[0], digits)}, {num(rows['hi'].iloc[0], digits)}]"
    if interval is not None and all(np.isfinite(interval)):
        sd = f" ± {num(v.std(ddof=1), digits)} sd" if len(v) > 1 else ""
        return f"{num(v.mean(), digits)} [{num(interval[0], digits)}, {num(interval[1], digits)}]{sd}"
    return mean_sd(rows["value"], digits)


def hours(h: float) -> str:
    return f"{h:g}"


def mdbf_text(row: pd.Series) -> str:
    """MDBF with its interval, or its lower bound where the run never failed."""
    if np.isnan(row["estimate"]):
        return f"≥ {num(row['lower'])} (no failure)"
    return f"{num(row['estimate'])} [{num(row['lower'])}, {num(row['upper'])}]"
