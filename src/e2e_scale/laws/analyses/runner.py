"""The state one run of the protocol shares between its steps: settings, rungs, skips, warnings, bootstrap.

Each analysis step is a function in its own module taking a :class:`Runner`; the runner holds what they
share (the curves, the ladder the rungs are indexed by, the bootstrap stream, the report's skip list).
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from e2e_scale.laws import api
from e2e_scale.laws.bootstrap import BootstrapFit, bootstrap_fit, interval, rung_intervals
from e2e_scale.laws.data import Curve, scenario_sort_key
from e2e_scale.laws.errors import FitFailedError, LawInputError
from e2e_scale.laws.fitting import FitResult
from e2e_scale.laws.settings import ProtocolSettings

log = logging.getLogger(__name__)

PARAM_ORDER = ("beta", "c", "eps_inf", "gamma", "eps_0", "alpha")


@dataclass
class Analysis:
    """Everything the protocol produced: tables, what was skipped and why, warnings, data for figures."""

    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    skipped: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    plots: dict[str, dict[str, Any]] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def group_label(backbone: str, cameras: int) -> str:
    return f"{backbone}-{cameras}cam"


def fmt_rungs(hours: Any) -> str:
    return ", ".join(f"{h:g} h" for h in hours)


class Runner:
    """One run of the protocol; holds the shared state (settings, ladder, bootstrap stream, notes)."""

    def __init__(self, curves: dict[tuple, Curve], settings: ProtocolSettings, progress: bool) -> None:
        settings = settings.canonical()
        settings.check()
        self.s = settings
        self.level = settings.bootstrap.level
        self.out = Analysis()
        self.progress = progress
        self.bar: tqdm | None = None
        #: (B, n) replicate values of each curve's rungs (None: no bootstrap), for paired differences
        self.rung_reps: dict[tuple, np.ndarray | None] = {}
        self.curves = {k: self._with_intervals(k, c) for k, c in curves.items()}
        if settings.ladder_hours is not None:
            self.ladder = np.asarray(settings.ladder_hours, float)
        else:  # every hours value of the input: a curve lacking one that others have is named, not shifted
            self.ladder = np.unique(np.concatenate([c.rungs for c in curves.values()]))

    def _with_intervals(self, key: tuple, c: Curve) -> Curve:
        """``c`` with each rung's value interval: the resampling the fits use (evaluate's replicates and
        the seeds), or, for one seed without replicates, the interval the input gives (display only)."""
        from dataclasses import replace

        spec = self.s.bootstrap
        rng = np.random.default_rng([spec.seed, zlib.crc32(("rungs/" + "/".join(map(str, key))).encode())])
        lo, hi, self.rung_reps[key] = rung_intervals(c.per_seed, self.level, spec.replicates, rng, c.draws)
        if c.draws is None and len(c.seeds) == 1 and c.lo is not None and c.hi is not None:
            lo, hi = c.lo[0], c.hi[0]
        return replace(c, value_lo=lo, value_hi=hi)

    def interval_source(self, c: Curve) -> str:
        """How the interval of ``c``'s values is made, in words (the rungs table and the report)."""
        parts = []
        if c.draws is not None and np.isfinite(c.draws).any():
            parts.append("evaluate's bootstrap over test samples")
        if len(c.seeds) > 1:
            parts.append(f"{len(c.seeds)} seeds resampled")
        if not parts:
            has_input = c.lo is not None and np.isfinite(c.lo).any()
            return "input lo/hi (shown; fits treat values as exact)" if has_input else "none (values exact)"
        return " + ".join(parts)

    # ---- rungs by hours ----------------------------------------------------------------------------------
    def rungs(self, first: int, count: int) -> np.ndarray | None:
        """Hours of ladder rungs ``first`` .. ``first + count - 1`` (None when the ladder is shorter)."""
        if first + count > self.ladder.size:
            return None
        return self.ladder[first : first + count]

    def take(self, c: Curve, hours: np.ndarray) -> tuple[np.ndarray | None, list[float]]:
        """Indexes of the rungs named ``hours`` (nominal sizes) in curve ``c``, or None and the rungs ``c``
        has no point at. The fits then use ``c.hours[idx]``: what those rungs hold."""
        missing = [float(h) for h in hours if not np.any(np.isclose(c.rungs, h, rtol=1e-9))]
        if missing:
            return None, missing
        return np.array([int(np.flatnonzero(np.isclose(c.rungs, h, rtol=1e-9))[0]) for h in hours]), []

    def ladder_reason(self, need: int) -> str:
        return f"the ladder has {self.ladder.size} rungs ({fmt_rungs(self.ladder)}), this step needs {need}"

    # ---- small helpers -------------------------------------------------------------------------------------
    def skip(self, step: str, where: str, reason: str) -> None:
        self.out.skipped.append({"step": step, "where": where, "reason": reason})
        log.info("skipped %s for %s: %s", step, where, reason)

    def note(self, line: str) -> None:
        """A note for the report, once however many curves give it."""
        if line not in self.out.notes:
            self.out.notes.append(line)
            log.info("%s", line)

    def warn(self, line: str) -> None:
        self.out.warnings.append(line)
        log.warning("%s", line)

    def try_fit(self, est: str, x: np.ndarray, y: np.ndarray, where: str) -> tuple[FitResult | None, str]:
        s = self.s
        try:
            res = api.fit(
                est,
                x,
                y,
                objective=s.objective,
                candidates=s.estimators,
                val_points=s.selection_val_rungs,
                tie_tolerance=s.tie_tolerance,
            )
        except (FitFailedError, LawInputError) as err:
            return None, str(err)
        if res.diagnostics.duplicates_averaged:
            self.warn(f"{where}: duplicate hours averaged: {res.diagnostics.duplicates_averaged}")
        return res, ""

    def boot(
        self, res: FitResult, c: Curve, tag: str, idx: np.ndarray | slice = slice(None), norm: float = 1.0
    ) -> BootstrapFit | None:
        """Bootstrap of ``res``, fitted to rungs ``idx`` of ``c`` divided by ``norm``: seeds, evaluate's
        replicates of each value (where ``c`` has them) and the fitting points resampled."""
        spec = self.s.bootstrap
        if spec.replicates <= 0:
            return None
        rng = np.random.default_rng([spec.seed, zlib.crc32(tag.encode())])
        bf = bootstrap_fit(res, c.per_seed[:, idx] / norm, spec, rng, c.draws_at(idx, norm))
        if self.bar is not None:
            self.bar.update()
        if bf.n_ok < 0.5 * spec.replicates:
            self.out.notes.append(f"{tag}: only {bf.n_ok} of {spec.replicates} bootstrap refits converged")
        return bf

    def param_cols(self, res: FitResult, bf: BootstrapFit | None) -> dict[str, float]:
        row: dict[str, float] = {}
        pb = bf.params() if bf is not None else {}
        params = res.params
        for k in (*PARAM_ORDER, *(k for k in params if k not in PARAM_ORDER)):
            if k not in params:
                continue
            row[k] = params[k]
            lo, hi = interval(pb[k], self.level) if k in pb else (np.nan, np.nan)
            row[f"{k}_lo"], row[f"{k}_hi"] = lo, hi
        return row

    def hours_ci(self, samples: np.ndarray | None, what: str) -> dict[str, float]:
        """CI columns for hours samples, with a note when the interval is unbounded."""
        if samples is None or samples.size == 0:
            return {"lo": np.nan, "hi": np.nan, "unreachable_share": np.nan}
        lo, hi = interval(samples, self.level)
        share = float(np.mean(~np.isfinite(samples)))
        if not np.isfinite(hi):
            self.out.notes.append(
                f"{what}: the {self.level:.0%} interval is unbounded above; "
                f"{share:.0%} of bootstrap replicates find the target unreachable"
            )
        return {"lo": lo, "hi": hi, "unreachable_share": share}

    def flag_rising(self, res: FitResult, where: str) -> None:
        if res.diagnostics.rising:
            self.warn(
                f"{where}: the curve rises with data; fitted anyway, but a falling law cannot describe "
                "it and its predictions are not meaningful"
            )

    # ---- curves -------------------------------------------------------------------------------------------
    def groups(self) -> list[tuple[str, int]]:
        return sorted({(b, k) for (m, _s, b, k) in self.curves if m == self.s.metric})

    def scen_curves(self, backbone: str, cameras: int, metric: str | None = None) -> dict[str, Curve]:
        metric = metric or self.s.metric
        found = {
            s: c for (m, s, b, k), c in self.curves.items() if m == metric and b == backbone and k == cameras
        }
        return {s: found[s] for s in sorted(found, key=scenario_sort_key)}


def json_hours(v: float) -> float | str | None:
    """Hours for JSON: a number, 'unreachable' for an infinite prediction, None when there is none."""
    return (
        "unreachable"
        if not np.isfinite(v) and not np.isnan(v)
        else (None if np.isnan(v) else round(float(v), 1))
    )
