"""A benchmark of learning curves for the rules over M1-M4: each law's family with noise, and the paper's.

Every curve has ten rungs (16 ... 8192 h, the paper's ladder). Each estimator and each rule is fitted on
the first eight (the rules score their candidates on the seventh and eighth, the paper's 1024 and 2048 h
validation split) and scored by the RMSLE of its prediction at the last two, the points the paper's
Table 1 extrapolates to. Rules: ``select`` (the paper's), ``average`` and ``always-M4``.

Curves:

- ``family``: each law M1-M4 at a few parameter sets (the paper's published ones where it prints them,
  Tables 2-4), times log-normal noise at several levels;
- ``paper``: the one curve the paper's printed numbers pin down without fitting it to its own test
  points: the first eight rungs of all-actions FDE on the 8-point M2 law of its Table 4 (fitted on
  16-2048 h), and the two held-out rungs its Table 1 prints as measured (0.936 m at 4,096 h, 0.912 m at
  8,192 h). Its first eight rungs lie on a law, so it measures how far each rule's law runs from the
  measured FDE, the paper's own optimism.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from e2e_scale.laws import estimators
from e2e_scale.laws.api import fit
from e2e_scale.laws.averaging import choose
from e2e_scale.laws.errors import FitFailedError, LawInputError

log = logging.getLogger(__name__)

HOURS = tuple(16.0 * 2.0**k for k in range(10))
FIT_POINTS = 8
RULES = ("select", "average", "always-M4")
#: parameter sets of each family: the paper's where it prints them (Tables 2, 3 and 4), else chosen so
#: the curve bends inside the ladder
FAMILIES: dict[str, tuple[dict[str, float], ...]] = {
    "M1": ({"beta": 2.0, "c": -0.1}, {"beta": 3.0, "c": -0.25}),
    "M2": (
        {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103},  # Table 4, 8 points
        {"beta": 0.873, "c": -0.348, "eps_inf": 0.6444},  # Table 2, lane change
        {"beta": 1.925, "c": -0.399, "eps_inf": 0.352},  # Table 3, MR@2m
    ),
    "M3": ({"beta": 1.365, "c": 0.110, "gamma": 0.0004}, {"beta": 1.2, "c": 0.3, "gamma": 0.002}),  # Table 2
    "M4": (
        {"beta": 50.0, "c": -1.0, "eps_inf": 0.5, "eps_0": 1.5, "alpha": 1.0},
        {"beta": 8.0, "c": -0.6, "eps_inf": 0.3, "eps_0": 1.2, "alpha": 0.5},
    ),
}
NOISE = (0.005, 0.01, 0.02, 0.04)
#: Table 4's M2 fitted on 16-2048 h, all-actions FDE [m]; Table 1's measured FDE at 4096 and 8192 h [m]
PAPER_M2_8 = {"beta": 1.9488, "c": -0.3486, "eps_inf": 0.8103}
PAPER_HELD_OUT = (0.936, 0.912)


@dataclass(frozen=True)
class LearningCurve:
    name: str
    source: str  # family or paper
    hours: np.ndarray
    values: np.ndarray
    family: str = "paper"  # the law that drew it, or paper
    noise: float = float("nan")  # log-normal noise of its values [sd of ln y]


def family_curves(
    noise: Iterable[float] = NOISE, draws: int = 3, seed: int = 0, families: Sequence[str] = tuple(FAMILIES)
) -> list[LearningCurve]:
    """Each family's parameter sets times ``draws`` log-normal noise draws per level."""
    rng = np.random.default_rng(seed)
    x = np.asarray(HOURS)
    out = []
    for fam in families:
        est = estimators.get(fam)
        for i, params in enumerate(FAMILIES[fam]):
            clean = est.predict(est.theta(params), x)
            for sd in noise:
                for d in range(draws):
                    y = clean * np.exp(rng.normal(0.0, sd, x.size))
                    out.append(LearningCurve(f"{fam}#{i} noise {sd:g} draw {d}", "family", x, y, fam, sd))
    return out


def paper_curves() -> list[LearningCurve]:
    """The paper's all-actions FDE: Table 4's 8-point law on 16-2048 h, Table 1's measured FDE after."""
    x = np.asarray(HOURS)
    m2 = estimators.get("M2")
    first = m2.predict(m2.theta(PAPER_M2_8), x[:FIT_POINTS])
    return [LearningCurve("paper all-actions FDE", "paper", x, np.concatenate([first, PAPER_HELD_OUT]))]


def _rmsle(pred: np.ndarray, y: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.log(np.asarray(pred, float) / y) ** 2)))


def score_curve(c: LearningCurve, candidates: Sequence[str] = estimators.ESTIMATORS) -> dict[str, float]:
    """Held-out RMSLE of each estimator and each rule on one curve (NaN where a fit failed)."""
    x, y = c.hours[:FIT_POINTS], c.values[:FIT_POINTS]
    xt, yt = c.hours[FIT_POINTS:], c.values[FIT_POINTS:]
    row: dict[str, float] = {}
    avg = fit("average", x, y, candidates=candidates)
    fits = dict(avg.selection["fits"])
    for name in candidates:
        if name not in fits:  # weighted 0 by the average: still scored on its own
            try:
                fits[name] = fit(name, x, y)
            except (FitFailedError, LawInputError):
                continue
    for name in candidates:
        row[name] = _rmsle(fits[name].predict(xt), yt) if name in fits else np.nan
    scored = [s for s in avg.selection["scores"] if np.isfinite(s["mse_val"])]
    row["select"] = row[choose(scored, 0.01)["estimator"]]
    row["average"] = _rmsle(avg.predict(xt), yt)
    row["always-M4"] = row.get("M4", np.nan)
    return row


def run(curves: Sequence[LearningCurve]) -> pd.DataFrame:
    """One row per curve: its name and source, and the held-out RMSLE of every estimator and rule."""
    rows = []
    for c in curves:
        rows.append(
            {"curve": c.name, "source": c.source, "family": c.family, "noise": c.noise, **score_curve(c)}
        )
        log.info("%s: %s", c.name, {k: round(v, 4) for k, v in rows[-1].items() if isinstance(v, float)})
    return pd.DataFrame(rows)


def summary(table: pd.DataFrame, by: str = "source") -> pd.DataFrame:
    """Mean held-out RMSLE of each estimator and rule by ``by`` (source, family or noise), and over all."""
    cols = [*estimators.ESTIMATORS, *RULES]
    out = table.groupby(by)[cols].mean()
    out.index = out.index.map(str)
    out.loc["all curves"] = table[cols].mean()
    return out
