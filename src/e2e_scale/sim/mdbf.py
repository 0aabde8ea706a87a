"""Mean distance between failures with a Poisson confidence interval (paper §6.3's closed-loop metric).

Failures along the driven distance are modelled as a Poisson process: with k failures in D km the exact
(Garwood) interval of the rate gives the interval of MDBF = D / k. With no failure the estimate is not
infinite but a one-sided lower bound: "no failure in D km" means MDBF ≥ D / (-ln(1 - confidence)).
"""

from __future__ import annotations

import itertools
import math

from scipy.stats import chi2


def mdbf(distance_km: float, failures: int, confidence: float = 0.95) -> dict:
    """MDBF [km] with its interval; ``estimate`` is None (and ``lower`` a bound) when there was no failure."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence} must lie in (0, 1)")
    if distance_km < 0 or failures < 0:
        raise ValueError("distance and failures must be non-negative")
    k, d = int(failures), float(distance_km)
    if k == 0:
        bound = d / -math.log(1.0 - confidence) if d > 0 else 0.0
        return {
            "distance_km": d,
            "failures": 0,
            "estimate": None,
            "lower": bound,
            "upper": None,
            "confidence": confidence,
            "text": f"no failure in {d:.2f} km (MDBF >= {bound:.2f} km at {confidence:.0%})",
        }
    alpha = 1.0 - confidence
    rate_lo = chi2.ppf(alpha / 2, 2 * k) / 2  # failures, not per km
    rate_hi = chi2.ppf(1 - alpha / 2, 2 * k + 2) / 2
    est = d / k
    return {
        "distance_km": d,
        "failures": k,
        "estimate": est,
        "lower": d / rate_hi,
        "upper": d / rate_lo,
        "confidence": confidence,
        "text": f"MDBF {est:.2f} km [{d / rate_hi:.2f}, {d / rate_lo:.2f}] ({k} failures in {d:.2f} km)",
    }


def separation(small: dict, large: dict, factor: float = 3.0) -> dict:
    """Does the larger run's MDBF reach ``factor`` x the smaller's with disjoint intervals? (the test
    that closed loop separates rungs). ``small`` and ``large`` are :func:`mdbf` results; a run
    without failure counts with its lower bound (so the ratio is then itself a lower bound)."""
    big = large["estimate"] if large["estimate"] is not None else large["lower"]
    ref = small["estimate"] if small["estimate"] is not None else small["lower"]
    ratio = big / ref if ref > 0 else math.inf
    disjoint = small["upper"] is not None and large["lower"] > small["upper"]
    return {
        "ratio": ratio,
        "ratio_is_lower_bound": large["estimate"] is None,
        "disjoint": bool(disjoint),
        "met": bool(ratio >= factor and disjoint),
        "factor": factor,
    }


def pooled(distance_km: list[float], failures: list[int], confidence: float = 0.95) -> dict:
    """:func:`mdbf` of several drives of one rung (its seeds, instances) taken together: the failures of a
    Poisson process add over its distances, so the pool's interval is that of the summed counts."""
    return mdbf(float(sum(distance_km)), int(sum(failures)), confidence)


def _point(m: dict) -> float:
    """The estimate, or the lower bound of a run without failure (its ranking is then conservative)."""
    return m["estimate"] if m["estimate"] is not None else m["lower"]


def _upper(m: dict) -> float:
    return m["upper"] if m["upper"] is not None else math.inf


def step_verdict(before: dict, after: dict) -> str:
    """``improvement`` where the later rung's interval lies wholly above the earlier's, ``regression``
    where wholly below, else ``plateau`` (the intervals overlap: no change the data can show)."""
    if after["lower"] > _upper(before):
        return "improvement"
    if _upper(after) < before["lower"]:
        return "regression"
    return "plateau"


def read_curve(points: list[tuple[float, dict]], factor: float = 3.0) -> dict:
    """The MDBF curve read as the paper reads it (§6.3: improving, then holding): ``points`` are (hours,
    :func:`mdbf`) in any order. Each step between neighbouring rungs is judged by :func:`step_verdict`;
    the best rung's separation from the smallest (:func:`separation`) and every rung after the best whose
    interval lies wholly below the best's (a regression beyond the intervals) are named."""
    pts = sorted(points, key=lambda p: p[0])
    if len(pts) < 2:
        best_hours = pts[0][0] if pts else None
        return {"steps": [], "best_hours": best_hours, "separation": None, "regressions": [], "holds": False}
    steps = [(a[0], b[0], step_verdict(a[1], b[1])) for a, b in itertools.pairwise(pts)]
    best = max(range(len(pts)), key=lambda i: _point(pts[i][1]))
    best_hours, best_m = pts[best]
    regressions = [h for h, m in pts[best + 1 :] if _upper(m) < best_m["lower"]]
    sep = separation(pts[0][1], best_m, factor) if best > 0 else None
    return {
        "steps": steps,
        "best_hours": best_hours,
        "separation": sep,
        "regressions": regressions,
        "holds": bool(sep is not None and sep["met"] and not regressions),
    }
