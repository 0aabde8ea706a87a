"""Open-loop assessment of one held-out split: metrics with bootstrap intervals, for the model and for the
constant-velocity baseline on the same samples (paper §5: ADE, FDE, MR per action type and ODD class).

Pure: predictions, true waypoints and the samples' table in, a :class:`SplitAssessment` out; the evaluate
stage runs the model and writes the files.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.training import intervals, metrics, samples


@dataclass(frozen=True)
class IntervalSpec:
    """The bootstrap of a split's metrics: level, replicates, block length [s] (0: single samples), seed."""

    level: float
    replicates: int
    block_s: float
    seed: int

    @property
    def unit(self) -> str:
        """What one draw of the bootstrap resamples, in words."""
        if self.block_s > 0:
            return "contiguous blocks of block_s of one session, drawn with replacement"
        return "single samples, drawn with replacement"


@dataclass
class SplitAssessment:
    """The metrics of one split: ``metrics`` and ``baseline`` (constant velocity) as grouped metrics with
    ``*_lo``/``*_hi`` intervals; ``replicates`` the model's bootstrap replicates (fit-laws resamples them);
    ``errors`` ADE and FDE per sample; ``blocks`` the bootstrap's blocks; ``displacement`` per waypoint."""

    metrics: dict[str, Any]
    baseline: dict[str, Any]
    replicates: pd.DataFrame
    errors: pd.DataFrame
    blocks: int
    displacement: np.ndarray

    def describe(self) -> str:
        """One log line: samples, blocks, the model's ADE, FDE [interval] and MR beside constant velocity."""
        a, b = self.metrics["all"], self.baseline["all"]
        return (
            f"{a['n']} samples in {self.blocks} blocks  ADE {a['ade']:.3f}  FDE {a['fde']:.3f} "
            f"[{a.get('fde_lo', float('nan')):.3f}, {a.get('fde_hi', float('nan')):.3f}]  MR {a['mr']:.3f}  "
            f"(constant velocity: ADE {b['ade']:.3f}  FDE {b['fde']:.3f}  MR {b['mr']:.3f})"
        )


def assess_split(
    split: str,
    predicted: np.ndarray,
    waypoints: np.ndarray,
    table: pd.DataFrame,
    miss_threshold_m: float,
    spec: IntervalSpec,
) -> SplitAssessment:
    """Metrics of ``predicted`` against ``waypoints`` (n, k, 2) for the samples in ``table`` (session_id,
    state_index, timestamp_s, action, speed_mps and the ODD columns), and of constant velocity beside them,
    each with intervals from one block bootstrap (the same draws for both)."""
    found = metrics.grouped_metrics(predicted, waypoints, table, miss_threshold_m)
    cv = metrics.constant_velocity(table["speed_mps"].to_numpy(), samples.waypoint_times())
    baseline = metrics.grouped_metrics(cv, waypoints, table, miss_threshold_m)
    err = metrics.displacement(predicted, waypoints)
    boot = intervals.resampling(
        table["session_id"].to_numpy(),
        table["timestamp_s"].to_numpy(float),
        spec.block_s,
        spec.replicates,
        spec.level,
        spec.seed,
    )
    reps = intervals.grouped_replicates(err, table, boot, miss_threshold_m, metrics.SCENARIOS)
    intervals.attach_intervals(found, reps, boot.level)
    cv_err = metrics.displacement(cv, waypoints)
    cv_reps = intervals.grouped_replicates(cv_err, table, boot, miss_threshold_m, metrics.SCENARIOS)
    intervals.attach_intervals(baseline, cv_reps, boot.level)
    errors = table[["session_id", "state_index", "timestamp_s", "action"]].assign(
        split=split, ade=err.mean(axis=1), fde=err[:, -1]
    )
    return SplitAssessment(
        metrics=found,
        baseline=baseline,
        replicates=intervals.replicate_rows(split, reps),
        errors=errors,
        blocks=int(boot.counts.shape[1]),
        displacement=err,
    )


def headline(
    results: dict[str, dict[str, Any]], baseline: dict[str, dict[str, Any]], level: float
) -> dict[str, Any]:
    """The manifest's headline figures: ADE, FDE and MR of every split with their interval ends, and the
    constant-velocity baseline's, rounded for display."""
    keys = ("ade", "fde", "mr")
    return {
        **{f"{sp}_{k}": round(v["all"][k], 5) for sp, v in results.items() for k in keys},
        **{
            f"{sp}_{k}_{end}": round(v["all"].get(f"{k}_{end}", float("nan")), 5)
            for sp, v in results.items()
            for k in keys
            for end in ("lo", "hi")
        },
        "interval_level": float(level),
        **{f"{sp}_cv_{k}": round(v["all"][k], 5) for sp, v in baseline.items() for k in keys},
    }
