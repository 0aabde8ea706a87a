"""Figures of a whole study (matplotlib, Agg): open-loop scaling per action type, closed vs open loop.

Pure functions of DataFrames (what :mod:`e2e_scale.study` loads), so the report stage and the notebook draw
the same pictures. Hours are always on a log2 axis; every axis names its unit. Figures are drawn on
matplotlib's Agg canvas without pyplot, so importing this module never switches a notebook's backend.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from e2e_scale.laws.data import SCENARIO_LABELS, SCENARIO_ORDER

#: (hours) -> metric; how a fitted law is evaluated (e2e_scale.study.fitted_law bound to a table row)
Law = Callable[[np.ndarray], np.ndarray]


def _hours_axis(ax: Any) -> None:
    ax.set_xscale("log", base=2)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.set_xlabel("training data [h]")
    ax.grid(True, which="both", alpha=0.3)


def _save(fig: Any, path: Path, dpi: int) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)  # Agg, the default canvas of a bare Figure
    return path


def _group(backbone: Any, cameras: Any) -> str:
    return f"{backbone}-{int(cameras)}cam"


def _yerr(y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """(2, n) error bar lengths of ``y`` from its interval ends (None: no finite interval)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if not (np.isfinite(lo) & np.isfinite(hi)).any():
        return None
    lo, hi = np.where(np.isfinite(lo), lo, y), np.where(np.isfinite(hi), hi, y)
    return np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])


def _rung_interval(
    g_df: pd.DataFrame, mean: pd.Series, intervals: pd.DataFrame | None, group: str, scenario: str
) -> tuple[np.ndarray, np.ndarray]:
    """Interval ends of each rung's mean in ``mean`` (indexed by nominal hours): fit-laws' rungs table
    (seeds and test samples resampled) where given, else the run's own ``lo``/``hi`` for one seed."""
    nan = np.full(len(mean), np.nan)
    if intervals is not None and len(intervals):
        t = intervals[(intervals["group"] == group) & (intervals["scenario"] == scenario)]
        if "metric" in t and "metric" in g_df and g_df["metric"].nunique() == 1:
            t = t[t["metric"] == g_df["metric"].iloc[0]]
        t = t.groupby("rung_hours")[["lo", "hi"]].mean()
        if len(t):
            return t["lo"].reindex(mean.index).to_numpy(float), t["hi"].reindex(mean.index).to_numpy(float)
    if {"lo", "hi"} <= set(g_df.columns) and g_df.groupby("hours")["seed"].nunique().max() == 1:
        by = g_df.groupby("hours")[["lo", "hi"]].mean()
        return by["lo"].reindex(mean.index).to_numpy(float), by["hi"].reindex(mean.index).to_numpy(float)
    return nan, nan


def scaling_by_action(
    points: pd.DataFrame,
    laws: dict[tuple[str, str], tuple[str, Law]],
    path: Path,
    metric_label: str = "FDE [m]",
    dpi: int = 110,
    intervals: pd.DataFrame | None = None,
) -> Path | None:
    """One panel per action type: the metric against hours per backbone/cameras group (mean over seeds,
    seeds as small dots, each rung's interval as an error bar) with the group's fitted law
    (``laws[(group, scenario)] = (estimator, law)``), extended a factor of four beyond the largest rung:
    the paper's Figure 1 on this study's numbers. Points sit at the hours each rung holds
    (``achieved_hours`` where the table has it), where the laws are fitted; ``intervals`` is fit-laws'
    rungs table (group, scenario, rung_hours, lo, hi), else a single seed's own ``lo``/``hi``."""
    if points.empty:
        return None
    scenarios = [s for s in SCENARIO_ORDER if s in set(points["scenario"])]
    if not scenarios:
        return None
    cols = min(len(scenarios), 2)
    rows = int(np.ceil(len(scenarios) / cols))
    fig = Figure(figsize=(5.2 * cols, 3.7 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    groups = sorted({_group(b, c) for b, c in zip(points["backbone"], points["cameras"], strict=True)})
    colour = {g: f"C{i}" for i, g in enumerate(groups)}
    for ax, sc in zip(axes.ravel(), scenarios, strict=False):
        sub = points[points["scenario"] == sc]
        for (b, c), g_df in sub.groupby(["backbone", "cameras"]):
            g = _group(b, c)
            mean = g_df.groupby("hours")["value"].mean()
            x = mean.index.to_numpy(float)
            if "achieved_hours" in g_df:
                x = (
                    g_df.groupby("hours")["achieved_hours"]
                    .mean()
                    .reindex(mean.index)
                    .fillna(mean.index.to_series())
                )
                x = x.to_numpy(float)
            if g_df["seed"].nunique() > 1:
                ax.plot(
                    g_df["hours"].map(dict(zip(mean.index, x, strict=True))),
                    g_df["value"],
                    ".",
                    color=colour[g],
                    ms=3,
                    alpha=0.5,
                )
            y = mean.to_numpy(float)
            lo, hi = _rung_interval(g_df, mean, intervals, g, sc)
            ax.errorbar(
                x,
                y,
                yerr=_yerr(y, lo, hi),
                fmt="o",
                color=colour[g],
                ms=5,
                capsize=3,
                label=f"{g} observed (interval)",
            )
            if (g, sc) in laws:
                name, law = laws[(g, sc)]
                xs = np.geomspace(float(x.min()), float(x.max()) * 4.0, 200)
                ax.plot(xs, law(xs), "-", color=colour[g], label=f"{g} {name} fit")
        ax.set_title(SCENARIO_LABELS.get(sc, sc), fontsize=9)
        _hours_axis(ax)
        ax.set_ylabel(metric_label)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(scenarios) :]:
        ax.set_visible(False)
    return _save(fig, path, dpi)


def closed_vs_open_loop(
    fde: pd.DataFrame,
    mdbf: pd.DataFrame,
    path: Path,
    baseline: pd.DataFrame | None = None,
    dpi: int = 110,
) -> Path | None:
    """Two panels against training hours: open-loop FDE (mean over seeds, with the run's bootstrap interval
    for one seed or the seeds' standard deviation for several; the constant-velocity baseline dashed) and
    closed-loop MDBF with its Poisson interval as error bars; a run without failure has no
    estimate, only a lower bound, drawn as an upward triangle at that bound with an arrow.

    ``fde``: hours, value, backbone, cameras, seed (one metric, scenario and split); ``mdbf``: hours,
    backbone, cameras, seed, estimate (NaN: no failure), lower, upper, confidence (one scenario).
    """
    if mdbf.empty:
        return None
    fig = Figure(figsize=(10.4, 3.9))
    ax_o, ax_c = fig.subplots(1, 2, sharex=True)
    groups = sorted(
        {_group(b, c) for df in (fde, mdbf) for b, c in zip(df["backbone"], df["cameras"], strict=True)}
    )
    colour = {g: f"C{i}" for i, g in enumerate(groups)}
    for (b, c), g_df in fde.groupby(["backbone", "cameras"]):
        mean = g_df.groupby("hours")["value"].agg(["mean", "std", "count"])
        err: Any = np.where(mean["count"] > 1, mean["std"].fillna(0.0), 0.0)
        if {"lo", "hi"} <= set(g_df.columns) and (mean["count"] == 1).all():
            ends = g_df.groupby("hours")[["lo", "hi"]].mean()
            bars = _yerr(mean["mean"].to_numpy(float), ends["lo"].to_numpy(float), ends["hi"].to_numpy(float))
            err = err if bars is None else bars
        g = _group(b, c)
        ax_o.errorbar(mean.index, mean["mean"], yerr=err, fmt="o-", color=colour[g], ms=4, capsize=3, label=g)
    if baseline is not None and not baseline.empty:
        for (b, c), g_df in baseline.groupby(["backbone", "cameras"]):
            mean = g_df.groupby("hours")["value"].mean()
            ax_o.plot(mean.index, mean.to_numpy(), "--", color=colour.get(_group(b, c), "0.4"), lw=1)
        ax_o.plot([], [], "--", color="0.4", lw=1, label="constant velocity")
    _hours_axis(ax_o)
    ax_o.set_ylabel("open-loop FDE [m]")
    ax_o.set_title("Open loop: final displacement error", fontsize=9)
    if len(fde):
        ax_o.legend(fontsize=7)
    conf = float(mdbf["confidence"].iloc[0]) if "confidence" in mdbf else 0.95
    hit = mdbf[mdbf["estimate"].notna()]
    free = mdbf[mdbf["estimate"].isna()]
    for (b, c), g_df in hit.groupby(["backbone", "cameras"]):
        est = g_df["estimate"].to_numpy(float)
        yerr = np.vstack([est - g_df["lower"].to_numpy(float), g_df["upper"].to_numpy(float) - est])
        ax_c.errorbar(
            g_df["hours"],
            est,
            yerr=yerr,
            fmt="o",
            color=colour[_group(b, c)],
            ms=5,
            capsize=3,
            label=_group(b, c),
        )
    for (b, c), g_df in free.groupby(["backbone", "cameras"]):
        col = colour[_group(b, c)]
        ax_c.plot(
            g_df["hours"],
            g_df["lower"],
            "^",
            color=col,
            ms=7,
            mfc="none",
            label=f"{_group(b, c)}: no failure",
        )
        for x, y in zip(g_df["hours"], g_df["lower"], strict=True):
            ax_c.annotate("", xy=(x, y * 1.8), xytext=(x, y), arrowprops={"arrowstyle": "->", "color": col})
    _hours_axis(ax_c)
    ax_c.set_yscale("log")
    ax_c.set_ylabel("MDBF [km]")
    ax_c.set_title(f"Closed loop: mean distance between failures ({conf:.0%} Poisson interval)", fontsize=9)
    ax_c.legend(fontsize=7)
    return _save(fig, path, dpi)
