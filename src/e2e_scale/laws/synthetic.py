"""Paper-like scaling curves from the published parameters: for the example CSV, tests and the benchmark.

Shapes come from the paper's Table 2 (lane keeping and lane change M2, turning M3, on FDE divided by its
maximum) and Table 3 (all actions: FDE, ADE and MR@2m with M2). Each is scaled so that RN18 with one
camera lands on the FDE the paper reports at 8192 h (Table 1's targets). RN50 is RN18's law evaluated at
``k x``, with ``k`` chosen so RN50 reaches RN18's 8192-h FDE at the hours §6.2.2 reports (about 3,000 h
overall, 2,970 lane keeping, 1,815 lane change, 2,597 turning). Three cameras (RN18, up to 1024 h, as the
paper trained them) leave lane keeping unchanged and improve lane change and turning by 4.5 %.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from e2e_scale.laws import estimators

HOURS = tuple(16.0 * 2.0**k for k in range(10))  # 16 ... 8192 h
#: (estimator, normalised parameters) per (scenario, metric); from the paper's Tables 2 and 3
SHAPES: dict[tuple[str, str], tuple[str, dict[str, float]]] = {
    ("all", "fde"): ("M2", {"beta": 1.358, "c": -0.396, "eps_inf": 0.543}),
    ("all", "ade"): ("M2", {"beta": 1.464, "c": -0.417, "eps_inf": 0.520}),
    ("all", "mr"): ("M2", {"beta": 1.925, "c": -0.399, "eps_inf": 0.352}),
    ("lane_keeping", "fde"): ("M2", {"beta": 1.422, "c": -0.413, "eps_inf": 0.5457}),
    ("lane_change", "fde"): ("M2", {"beta": 0.873, "c": -0.348, "eps_inf": 0.6444}),
    ("turning", "fde"): ("M3", {"beta": 1.365, "c": 0.110, "gamma": 0.0004}),
}
#: RN18 1-camera FDE at 8192 h (Table 1) [m]
FDE_8192 = {"all": 0.912, "lane_keeping": 0.880, "lane_change": 1.543, "turning": 1.731}
#: hours RN50 needs for RN18's 8192-h FDE (§6.2.2) [h]
RN50_HOURS = {"all": 3000.0, "lane_keeping": 2970.0, "lane_change": 1815.0, "turning": 2597.0}
#: ADE [m] and MR@2m [fraction] at 8192 h relative to FDE (a typical ratio for 4-s horizons)
METRIC_SCALE = {"fde": 1.0, "ade": 0.42, "mr": 0.18}
THREE_CAM_GAIN = {"all": 0.0, "lane_keeping": 0.0, "lane_change": 0.045, "turning": 0.045}


def _law(scenario: str, metric: str) -> tuple[estimators.Estimator, np.ndarray, float]:
    """Estimator, theta and scale for a curve: FDE-shaped per scenario, metric-shaped per metric."""
    # ADE and MR of one action type take the all-actions shape of that metric, scaled to the action's FDE
    est_name, params = SHAPES.get((scenario, metric), SHAPES[("all", metric)])
    est = estimators.get(est_name)
    theta = est.theta(params)
    scale = FDE_8192[scenario] * METRIC_SCALE[metric] / float(est.predict(theta, [HOURS[-1]])[0])
    return est, theta, scale


def paper_like_points(
    backbones: tuple[str, ...] = ("rn18", "rn50"),
    metrics: tuple[str, ...] = ("fde", "ade", "mr"),
    scenarios: tuple[str, ...] = tuple(FDE_8192),
    seeds: int = 1,
    noise: float = 0.01,
    three_cameras: bool = False,
    hours: tuple[float, ...] = HOURS,
    seed: int = 0,
) -> pd.DataFrame:
    """Long table (hours, value, metric, scenario, backbone, cameras, seed), log-normal noise ``noise``."""
    rng = np.random.default_rng(seed)
    x = np.asarray(hours, float)
    rows = []
    configs = [(b, 1) for b in backbones] + ([("rn18", 3)] if three_cameras and "rn18" in backbones else [])
    for backbone, cams in configs:
        for sc in scenarios:
            for m in metrics:
                est, theta, scale = _law(sc, m)
                k = HOURS[-1] / RN50_HOURS[sc] if backbone == "rn50" else 1.0
                xs = x[x <= 1024.0] if cams == 3 else x
                clean = (
                    scale * est.predict(theta, k * xs) * (1.0 - (THREE_CAM_GAIN[sc] if cams == 3 else 0.0))
                )
                for s in range(seeds):
                    vals = clean * np.exp(rng.normal(0.0, noise, xs.size))
                    rows += [
                        {
                            "hours": h,
                            "value": v,
                            "metric": m,
                            "scenario": sc,
                            "backbone": backbone,
                            "cameras": cams,
                            "seed": s,
                        }
                        for h, v in zip(xs, vals, strict=True)
                    ]
    return pd.DataFrame(rows)
