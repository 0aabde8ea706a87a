"""Open-loop metrics (paper §5): ADE, FDE and MR (endpoint miss beyond 2 m), overall and per group."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

MISS_THRESHOLD_M = 2.0

#: scenario name (as fit-laws reads it) -> actions of the label contract it holds
SCENARIOS: dict[str, tuple[str, ...]] = {
    "all": ("lane_keep", "lane_change_left", "lane_change_right", "turn"),
    "lane_keeping": ("lane_keep",),
    "lane_change_left": ("lane_change_left",),
    "lane_change_right": ("lane_change_right",),
    "lane_change": ("lane_change_left", "lane_change_right"),
    "turning": ("turn",),
}
ODD_COLUMNS = ("road_type", "daylight", "surface")


def displacement(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(N, T) Euclidean distance per waypoint [m]."""
    return np.linalg.norm(np.asarray(pred, float) - np.asarray(true, float), axis=-1)


def summarize(dist: np.ndarray, threshold_m: float = MISS_THRESHOLD_M) -> dict[str, float]:
    """ADE (mean over samples and steps), FDE (mean final error), MR (share of final errors > threshold)."""
    if len(dist) == 0:
        return {"n": 0, "ade": float("nan"), "fde": float("nan"), "mr": float("nan")}
    return {
        "n": len(dist),
        "ade": float(dist.mean()),
        "fde": float(dist[:, -1].mean()),
        "mr": float((dist[:, -1] > threshold_m).mean()),
    }


def grouped_metrics(
    pred: np.ndarray, true: np.ndarray, table: pd.DataFrame, threshold_m: float = MISS_THRESHOLD_M
) -> dict:
    """{"all", "by_action": {scenario: ...}, "by_odd": {column: {class: ...}}} for one split."""
    dist = displacement(pred, true)
    action = table["action"].to_numpy()
    out: dict = {"all": summarize(dist, threshold_m), "by_action": {}, "by_odd": {}}
    for name, acts in SCENARIOS.items():
        if name != "all":
            out["by_action"][name] = summarize(dist[np.isin(action, acts)], threshold_m)
    for col in ODD_COLUMNS:
        if col in table:
            values = table[col].astype(str).to_numpy()
            out["by_odd"][col] = {v: summarize(dist[values == v], threshold_m) for v in sorted(set(values))}
    return out


def long_rows(split_metrics: Mapping[str, dict], meta: Mapping[str, object]) -> list[dict]:
    """fit-laws input rows (hours, value, metric, scenario, ...) of every split, metric and scenario; with
    ``lo``/``hi`` where the metrics carry a bootstrap interval (``<metric>_lo``, ``training.intervals``)."""
    rows = []
    for split, m in split_metrics.items():
        groups = {"all": m["all"], **m["by_action"]}
        for scenario, values in groups.items():
            for metric in ("ade", "fde", "mr"):
                if values["n"]:
                    rows.append(
                        {
                            **meta,
                            "split": split,
                            "scenario": scenario,
                            "metric": metric,
                            "value": values[metric],
                            "n": values["n"],
                            "lo": values.get(f"{metric}_lo", float("nan")),
                            "hi": values.get(f"{metric}_hi", float("nan")),
                        }
                    )
    return rows


def constant_velocity(speed_mps: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(N, T, 2) straight ahead at the current speed in the ego frame: the baseline every rung must beat."""
    v = np.asarray(speed_mps, float)[:, None]
    forward = v * np.asarray(times_s, float)[None, :]
    return np.stack([forward, np.zeros_like(forward)], axis=-1)
