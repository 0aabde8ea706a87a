"""The paper's figures for fitted laws (matplotlib, Agg): scenarios, metrics, number of points, estimators.

Each figure plots the observed points, with each rung's interval as an error bar (the one the fits'
bootstrap resamples), and the fitted curves on a log-hours axis, extended a factor of four beyond the
largest rung so the extrapolation that the tables quote is visible.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from e2e_scale.laws.data import METRIC_LABELS, SCENARIO_LABELS

COLOURS = {"M1": "tab:gray", "M2": "tab:blue", "M3": "tab:green", "M4": "tab:red"}


def _grid(x: np.ndarray, factor: float = 4.0) -> np.ndarray:
    return np.geomspace(float(np.min(x)), float(np.max(x)) * factor, 200)


def _finish(ax: Any, ylabel: str) -> None:
    ax.set_xscale("log", base=2)
    ax.set_xlabel("training data [h]")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def observed(ax: Any, curve: Any, scale: float = 1.0, **kw: Any) -> Any:
    """The curve's points (divided by ``scale``) at the hours they hold, with their intervals as error
    bars where they have one."""
    y = np.asarray(curve.values, float) / scale
    lo, hi = curve.value_lo, curve.value_hi
    if lo is None or hi is None or not np.isfinite(lo).any():
        return ax.errorbar(curve.hours, y, fmt="o", **kw)
    lo = np.where(np.isfinite(lo), np.asarray(lo, float) / scale, y)
    hi = np.where(np.isfinite(hi), np.asarray(hi, float) / scale, y)
    yerr = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
    return ax.errorbar(curve.hours, y, yerr=yerr, fmt="o", capsize=2.5, elinewidth=0.9, **kw)


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: the normalised figures: how each labels its curves, and its title after the group
NORMALISED = {
    "scenarios": (lambda c: SCENARIO_LABELS.get(c.scenario, c.scenario), "FDE per action type, normalised"),
    "metrics": (lambda c: METRIC_LABELS.get(c.metric, c.metric), "metrics normalised, M2 fits"),
}


def normalised(kind: str, entries: list[tuple], group: str, path: Path) -> Path | None:
    """Curves divided by their maximum, with their fitted laws: the paper's Figures 5 (``scenarios``, FDE
    per action type) and 6 (``metrics``, FDE/ADE/MR@2m)."""
    if not entries:
        return None
    label_of, title = NORMALISED[kind]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (curve, res, norm) in enumerate(entries):
        colour = f"C{i}"
        observed(ax, curve, norm, color=colour, ms=4)
        xs = _grid(curve.hours)
        ax.plot(xs, res.predict(xs), "-", color=colour, label=f"{label_of(curve)} [{res.name}]")
    ax.set_title(f"{group}: {title}", fontsize=9)
    _finish(ax, "normalised value (÷ max)")
    return _save(fig, path)


def _panels(n: int) -> tuple[Any, np.ndarray]:
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, axes.ravel()


def _scenario_panels(by_scenario: dict[str, tuple], group: str, path: Path, draw: Any) -> Path | None:
    """One panel per action type: its observed FDE, then ``draw(ax, xs, curve, fits)`` adds the laws."""
    if not by_scenario:
        return None
    fig, axes = _panels(len(by_scenario))
    for ax, (sc, (curve, fits)) in zip(axes, by_scenario.items(), strict=False):
        observed(ax, curve, color="k", ms=4, label="observed (interval: bars)")
        draw(ax, _grid(curve.hours), curve, fits)
        ax.set_title(f"{group}: {SCENARIO_LABELS.get(sc, sc)}", fontsize=9)
        _finish(ax, "FDE [m]")
    return _save(fig, path)


def estimators(comparison: dict[str, tuple], group: str, path: Path) -> Path | None:
    """All four estimators fitted on the full ladder, one panel per action type (appendix figure)."""

    def draw(ax: Any, xs: np.ndarray, curve: Any, fits: dict) -> None:
        for name, res in fits.items():
            label = f"{name} (RMSLE {res.diagnostics.rmsle:.3f})"
            ax.plot(xs, res.predict(xs), "-", color=COLOURS.get(name), label=label)

    return _scenario_panels(comparison, group, path, draw)


def points(by_scenario: dict[str, tuple], group: str, path: Path) -> Path | None:
    """M2 fitted on the first k rungs, for each k (appendix Figure 8)."""

    def draw(ax: Any, xs: np.ndarray, curve: Any, fits: list) -> None:
        for i, (k, res) in enumerate(fits):
            ax.plot(xs, res.predict(xs), "-", color=f"C{i}", label=f"{res.name} on {k} points")
            ax.axvline(curve.hours[k - 1], color=f"C{i}", lw=0.6, ls=":")

    return _scenario_panels({sc: v for sc, v in by_scenario.items() if v[1]}, group, path, draw)


def model_size(pairs: list[tuple], path: Path) -> Path | None:
    """Baseline and larger backbone FDE with fitted laws per action type (the paper's Figure 1)."""
    if not pairs:
        return None
    fig, axes = _panels(len(pairs))
    for ax, (sc, entries) in zip(axes, pairs, strict=False):
        for i, (label, curve, res, norm) in enumerate(entries):
            observed(ax, curve, color=f"C{i}", ms=4)
            xs = _grid(curve.hours)
            ax.plot(xs, np.asarray(res.predict(xs)) * norm, "-", color=f"C{i}", label=f"{label} [{res.name}]")
        ax.set_title(SCENARIO_LABELS.get(sc, sc), fontsize=9)
        _finish(ax, "FDE [m]")
    return _save(fig, path)
