"""Scaling curves from a long table of metrics: validation, duplicates, seeds.

The input is one row per (metric, scenario, backbone, cameras, seed, hours) with its ``value``: what the
evaluate stage will publish, and what users write by hand (``hours`` and ``value`` are enough; the other
columns default to one FDE curve of scenario ``all``).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.laws.errors import LawInputError
from e2e_scale.laws.fitting import MIN_POINTS

log = logging.getLogger(__name__)

REQUIRED = ("hours", "value")
#: columns evaluate's metrics.csv carries that fitting does not use (samples per point, the split): no warning
INFORMATIONAL = ("n", "split")
#: optional numeric columns: the hours a rung really holds (fitted instead of ``hours``, which names the
#: rung) and the value's interval (evaluate's bootstrap); absent: ``hours`` itself and no interval
NUMERIC_OPTIONAL = ("achieved_hours", "lo", "hi")
OPTIONAL_DEFAULTS: dict[str, object] = {
    "metric": "fde",
    "scenario": "all",
    "backbone": "model",
    "cameras": 1,
    "seed": 0,
}
CURVE_KEY = ("metric", "scenario", "backbone", "cameras")
SCENARIO_ORDER = ("all", "lane_keeping", "lane_change", "turning")
SCENARIO_ALIASES = {
    "overall": "all",
    "none": "lane_keeping",
    "lane keeping": "lane_keeping",
    "keep": "lane_keeping",
    "lane_keep": "lane_keeping",
    "lane change": "lane_change",
    "lane_changing": "lane_change",
    "turn": "turning",
    "turns": "turning",
}
METRIC_ALIASES = {"mr@2m": "mr", "mr_2m": "mr", "mr2m": "mr", "miss_rate": "mr"}
SCENARIO_LABELS = {
    "all": "All",
    "lane_keeping": "None (Lane keeping)",
    "lane_change": "Lane change",
    "turning": "Turning",
}
METRIC_LABELS = {"fde": "FDE", "ade": "ADE", "mr": "MR@2m"}


@dataclass(frozen=True)
class Curve:
    """One metric against hours for one (scenario, backbone, cameras), averaged over seeds.

    ``hours`` are what each rung holds (the x every law is fitted at); ``nominal`` the sizes the ladder
    names the rungs by (the protocol selects rungs by them). ``draws`` are evaluate's bootstrap replicates
    of each value, which fit-laws resamples instead of treating the values as exact.
    """

    metric: str
    scenario: str
    backbone: str
    cameras: int
    hours: np.ndarray  # (n,) ascending: achieved hours, mean over seeds [h]
    values: np.ndarray  # (n,) mean over seeds
    per_seed: np.ndarray  # (S, n), NaN where a seed lacks a rung
    seeds: tuple[int, ...]
    nominal: np.ndarray | None = None  # (n,) nominal rung sizes [h]; None: the same as hours
    lo: np.ndarray | None = None  # (S, n) each value's interval from the input (NaN: none)
    hi: np.ndarray | None = None
    draws: np.ndarray | None = None  # (S, n, R) evaluate's bootstrap replicates (NaN: none)
    value_lo: np.ndarray | None = None  # (n,) interval of each rung's value (Runner sets it; NaN: none)
    value_hi: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.hours.size)

    @property
    def rungs(self) -> np.ndarray:
        """The rungs' nominal sizes [h]: what the ladder and the protocol call them."""
        return self.hours if self.nominal is None else self.nominal

    def draws_at(self, idx: np.ndarray | slice = slice(None), scale: float = 1.0) -> np.ndarray | None:
        """(S, k, R) replicates of rungs ``idx`` divided by ``scale`` (None without replicates)."""
        return None if self.draws is None else self.draws[:, idx, :] / scale

    @property
    def label(self) -> str:
        return f"{self.metric}/{self.scenario}/{self.backbone}/{self.cameras}cam"


def scenario_sort_key(name: str) -> tuple[int, str]:
    return (SCENARIO_ORDER.index(name), name) if name in SCENARIO_ORDER else (len(SCENARIO_ORDER), name)


def _canon(series: pd.Series, aliases: dict[str, str]) -> pd.Series:
    s = series.astype(str).str.strip().str.lower()
    return s.map(lambda v: aliases.get(v, v.replace(" ", "_")))


def read_points(path: Path) -> pd.DataFrame:
    """The CSV at ``path`` as a validated long table (see :func:`validate_points`)."""
    if not path.is_file():
        raise LawInputError(
            f"fit_laws.input={path}: no such file; give a CSV with columns hours,value[,metric,"
            "scenario,backbone,cameras,seed]"
        )
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise LawInputError(
            f"{path}: not a readable CSV ({type(err).__name__}: {str(err).splitlines()[0]})"
        ) from None
    return validate_points(df, source=str(path))


def validate_points(df: pd.DataFrame, source: str = "input") -> pd.DataFrame:
    """Columns present, hours > 0, values finite and >= 0, labels canonical; one error line naming rows."""
    df = df.rename(columns={c: str(c).strip().lower() for c in df.columns})
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise LawInputError(
            f"{source}: missing column(s) {missing}; need hours,value and any of {list(OPTIONAL_DEFAULTS)}"
        )
    if df.empty:
        raise LawInputError(f"{source}: no rows")
    out = pd.DataFrame(
        {
            "hours": pd.to_numeric(df["hours"], errors="coerce"),
            "value": pd.to_numeric(df["value"], errors="coerce"),
        }
    )

    def rows(mask: np.ndarray) -> str:
        """CSV line numbers (header is line 1) of the first flagged rows."""
        return ", ".join(str(i + 2) for i in np.flatnonzero(mask)[:5]) + (" ..." if mask.sum() > 5 else "")

    bad = out["hours"].isna() | out["value"].isna() | ~np.isfinite(out["hours"]) | ~np.isfinite(out["value"])
    if bad.any():
        raise LawInputError(
            f"{source}: {int(bad.sum())} row(s) with NaN or non-numeric hours/value (CSV line "
            f"{rows(bad.to_numpy())}); fix or remove them"
        )
    nonpos = out["hours"] <= 0
    if nonpos.any():
        raise LawInputError(
            f"{source}: {int(nonpos.sum())} row(s) with hours <= 0 (CSV line "
            f"{rows(nonpos.to_numpy())}); a rung has a positive number of hours"
        )
    negative = out["value"] < 0
    if negative.any():
        raise LawInputError(
            f"{source}: {int(negative.sum())} row(s) with a negative value (CSV line "
            f"{rows(negative.to_numpy())}); metrics are errors, >= 0"
        )
    # a value of 0 (e.g. MR@2m on a small lane-change subset) is data: its curve is skipped by
    # build_curves with the reason, the others are fitted
    for col in NUMERIC_OPTIONAL:
        out[col] = pd.to_numeric(df[col], errors="coerce") if col in df.columns else np.nan
    out["achieved_hours"] = out["achieved_hours"].where(out["achieved_hours"] > 0, out["hours"])
    for col, default in OPTIONAL_DEFAULTS.items():
        out[col] = df[col] if col in df.columns else default
        if out[col].isna().any():
            raise LawInputError(f"{source}: empty '{col}' in CSV line {rows(out[col].isna().to_numpy())}")
    out["metric"] = _canon(out["metric"], METRIC_ALIASES)
    out["scenario"] = _canon(out["scenario"], SCENARIO_ALIASES)
    out["backbone"] = out["backbone"].astype(str).str.strip().str.lower()
    for col in ("cameras", "seed"):
        num = pd.to_numeric(out[col], errors="coerce")
        if num.isna().any() or (num != num.round()).any():
            raise LawInputError(
                f"{source}: '{col}' must be whole numbers (CSV line "
                f"{rows((num.isna() | (num != num.round())).to_numpy())})"
            )
        out[col] = num.astype(int)
    extra = sorted(
        set(df.columns) - set(REQUIRED) - set(OPTIONAL_DEFAULTS) - set(INFORMATIONAL) - set(NUMERIC_OPTIONAL)
    )
    if extra:
        log.warning("%s: ignoring column(s) %s", source, extra)
    return out


def build_curves(
    points: pd.DataFrame, skipped: list[dict[str, str]] | None = None
) -> tuple[dict[tuple, Curve], list[str]]:
    """Curves keyed by (metric, scenario, backbone, cameras), plus warning lines for the report.

    Several rows for the same seed and hours are averaged (the warning names them). A curve no law can be
    fitted to (fewer than 3 distinct hours, or a value of 0, which has no logarithm) is left out with its
    reason, appended to ``skipped`` as a report row (step ``curve``); the other curves are kept.
    """
    warnings: list[str] = []
    skipped = [] if skipped is None else skipped

    def drop(label: str, reason: str) -> None:
        skipped.append({"step": "curve", "where": label, "reason": reason})
        warnings.append(f"{label}: {reason}")

    keys = [*CURVE_KEY, "seed", "hours"]
    points = points.copy()
    for col in NUMERIC_OPTIONAL:  # a long table from elsewhere may lack them
        if col not in points:
            points[col] = points["hours"] if col == "achieved_hours" else np.nan
    grouped = points.groupby(keys, sort=True)
    counts = grouped["value"].agg(["mean", "size"]).reset_index()
    for col in NUMERIC_OPTIONAL:
        counts[col] = grouped[col].mean().to_numpy()
    dups = counts[counts["size"] > 1]
    if len(dups):
        named = "; ".join(
            f"{r.metric}/{r.scenario}/{r.backbone}/{r.cameras}cam seed {r.seed} at {r.hours:g} h "
            f"({r.size} rows)"
            for r in dups.head(5).itertuples()
        )
        more = f" and {len(dups) - 5} more" if len(dups) > 5 else ""
        warnings.append(f"duplicate hours averaged: {named}{more}")
    curves: dict[tuple, Curve] = {}
    for key, grp in counts.groupby(list(CURVE_KEY), sort=True):
        wide = grp.pivot(index="seed", columns="hours", values="mean").sort_index(axis=1)
        hours = wide.columns.to_numpy(float)
        per_seed = wide.to_numpy(float)
        lo, hi, achieved = (
            grp.pivot(index="seed", columns="hours", values=col).reindex_like(wide).to_numpy(float)
            for col in ("lo", "hi", "achieved_hours")
        )
        metric, scenario, backbone, cameras = key
        label = f"{metric}/{scenario}/{backbone}/{cameras}cam"
        if hours.size < MIN_POINTS:
            drop(label, f"{hours.size} distinct hours; a law needs at least {MIN_POINTS}, skipped")
            continue
        zero = np.unique(grp.loc[grp["mean"] <= 0, "hours"].to_numpy(float))
        if zero.size:
            drop(
                label,
                f"value 0 at {', '.join(f'{h:g} h' for h in zero)}: a law is fitted in log space and "
                "cannot take it (e.g. no miss at all in a small subset); curve skipped, the others fitted",
            )
            continue
        if np.isnan(per_seed).any():
            warnings.append(f"{label}: not every seed has every rung; rung means use the seeds present")
        curves[(metric, scenario, backbone, int(cameras))] = Curve(
            metric=metric,
            scenario=scenario,
            backbone=backbone,
            cameras=int(cameras),
            hours=np.nanmean(achieved, axis=0),
            values=np.nanmean(per_seed, axis=0),
            per_seed=per_seed,
            seeds=tuple(int(s) for s in wide.index),
            nominal=hours,
            lo=lo,
            hi=hi,
        )
    if not curves:
        reasons = "; ".join(f"{d['where']}: {d['reason']}" for d in skipped[:3])
        raise LawInputError(f"no curve a law can be fitted to ({reasons}); nothing to fit")
    for w in warnings:
        log.warning("%s", w)
    return curves, warnings


def attach_draws(curves: dict[tuple, Curve], replicates: pd.DataFrame) -> dict[tuple, Curve]:
    """``curves`` with evaluate's bootstrap replicates as ``draws`` (S, n, R), matched by curve key, seed
    and nominal hours; a curve without replicates is returned as it is (its values then count as exact)."""
    from dataclasses import replace

    if replicates is None or replicates.empty:
        return curves
    reps = replicates.copy()
    reps["metric"] = _canon(reps["metric"], METRIC_ALIASES)
    reps["scenario"] = _canon(reps["scenario"], SCENARIO_ALIASES)
    reps["backbone"] = reps["backbone"].astype(str).str.strip().str.lower()
    R = int(reps["replicate"].max()) + 1
    out = dict(curves)
    for key, grp in reps.groupby(list(CURVE_KEY), sort=False):
        key = (str(key[0]), str(key[1]), str(key[2]), int(key[3]))
        c = curves.get(key)
        if c is None:
            continue
        seed_pos = {s: i for i, s in enumerate(c.seeds)}
        si = grp["seed"].map(seed_pos).to_numpy()
        hi = np.array([_rung_index(c.rungs, h) for h in grp["hours"].to_numpy(float)])
        ok = ~pd.isna(si) & (hi >= 0)
        draws = np.full((len(c.seeds), c.n, R), np.nan)
        draws[si[ok].astype(int), hi[ok], grp["replicate"].to_numpy(int)[ok]] = grp["value"].to_numpy(float)[
            ok
        ]
        out[key] = replace(c, draws=draws)
    return out


def _rung_index(rungs: np.ndarray, h: float) -> int:
    hit = np.flatnonzero(np.isclose(rungs, h, rtol=1e-9))
    return int(hit[0]) if hit.size else -1


_GROUP = re.compile(r"^(?P<backbone>.+)-(?P<cameras>\d+)cam$")


def split_group(group: str) -> tuple[str, int]:
    """'rn18-1cam' -> ('rn18', 1): fit-laws' group label back into backbone and camera count."""
    m = _GROUP.match(str(group))
    if not m:
        return str(group), 1
    return m["backbone"], int(m["cameras"])
