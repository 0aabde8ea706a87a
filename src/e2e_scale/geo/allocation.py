"""Clusters -> train/val/test by driving hours, keeping each split's ODD mix close to the target.

The paper's procedure (appendix "Data Curation Procedure"): grow the splits together by repeatedly drawing a
cluster at random from the smallest half of the remaining ones and giving it to the split whose fit
improves most; repeat with several seeds and keep the best assignment. Drawing from the small half first
leaves the big clusters for last, where only train (whose target is large) can still absorb them.

The fit of one split s with hours h_s, total hours H, hour ratio r_s and ODD shares p_s,d is

    f_s = |h_s - r_s H| / (r_s H)  +  w * mean_d TV(p_s,d, target_d)

(relative hour error, so the 2 % splits count as much as train; TV = total-variation distance, 1 for an
empty split). The objective of an assignment is the sum of f_s over the splits; the restart with the
smallest objective wins. A cluster whose hours exceed ``(1 + oversize) * r_s H`` can only go to a split
that can hold it, so clusters too large for val or test always go to train.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from e2e_scale.geo.odd import LAYOUT

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Growth:
    """Knobs of the randomised growth procedure, shared by the split and the cluster ladder."""

    weight: float = 1.0  # weight of the mean ODD TV distance against the relative hour error
    pool_share: float = 0.5  # each draw is from this smallest share of the remaining clusters
    oversize: float = 0.5  # a cluster above (1 + this) x a portion's target hours never goes there


@dataclass(frozen=True)
class Allocation:
    split: np.ndarray  # split index per cluster
    objective: float
    seed: int
    objectives: list[float]  # one per restart, in seed order


def category_sizes() -> np.ndarray:
    """Number of categories of each ODD dimension (the ``np.repeat`` counts of ``LAYOUT``)."""
    return np.array([len(c) for c in LAYOUT.categories])


def mean_tv(odd: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Mean over the ODD dimensions of the TV distance to the target, per row (1 for an empty row)."""
    starts = LAYOUT.starts
    totals = np.add.reduceat(odd, starts, axis=1)
    safe = np.where(totals > 0, totals, 1.0)
    shares = odd / np.repeat(safe, category_sizes(), axis=1)
    tv = 0.5 * np.add.reduceat(np.abs(shares - target), starts, axis=1)
    return np.where(totals > 0, tv, 1.0).mean(axis=1)


def fit_terms(
    hours: np.ndarray, odd: np.ndarray, goal: np.ndarray, target: np.ndarray, weight: float
) -> np.ndarray:
    """f_s for every row (split) of ``hours`` (n,) and ``odd`` (n, columns)."""
    return np.abs(hours - goal) / goal + weight * mean_tv(odd, target)


def objective(
    split: np.ndarray,
    cluster_hours: np.ndarray,
    cluster_odd: np.ndarray,
    ratios: np.ndarray,
    target: np.ndarray,
    weight: float = 1.0,
) -> float:
    """Sum of f_s over the splits for an assignment of clusters to splits."""
    k = len(ratios)
    hours = np.bincount(split, weights=cluster_hours, minlength=k)
    odd = np.stack([cluster_odd[split == s].sum(axis=0) for s in range(k)])
    goal = ratios * cluster_hours.sum()
    return float(fit_terms(hours, odd, goal, target, weight).sum())


def draw_order(cluster_hours: np.ndarray, rng: np.random.Generator, pool_share: float) -> np.ndarray:
    """The order the procedure draws clusters in: each draw uniform among the smallest ``pool_share`` of
    the clusters not drawn yet (ties by index). It does not depend on where the drawn clusters go."""
    n = len(cluster_hours)
    remaining = list(np.argsort(cluster_hours, kind="stable"))  # ascending hours
    draws = rng.random(n)
    out = np.empty(n, dtype=np.int64)
    for step in range(n):
        m = len(remaining)
        out[step] = remaining.pop(int(draws[step] * max(1, int(np.ceil(pool_share * m)))))
    return out


def grow(
    cluster_hours: np.ndarray,
    cluster_odd: np.ndarray,
    ratios: np.ndarray,
    target: np.ndarray,
    rng: np.random.Generator,
    growth: Growth | None = None,
) -> np.ndarray:
    """One randomised greedy pass: the split index of every cluster."""
    growth = growth or Growth()
    n, k = len(cluster_hours), len(ratios)
    goal = ratios * cluster_hours.sum()
    hours = np.zeros(k)
    odd = np.zeros((k, cluster_odd.shape[1]))
    current = fit_terms(hours, odd, goal, target, growth.weight)
    allowed = cluster_hours[:, None] <= (1.0 + growth.oversize) * goal[None, :]
    allowed[:, int(np.argmax(ratios))] = True  # the largest split takes anything
    out = np.full(n, -1, dtype=np.int64)
    for pick in draw_order(cluster_hours, rng, growth.pool_share):
        after = fit_terms(hours + cluster_hours[pick], odd + cluster_odd[pick], goal, target, growth.weight)
        gain = np.where(allowed[pick], current - after, -np.inf)
        s = int(np.argmax(gain))
        out[pick] = s
        hours[s] += cluster_hours[pick]
        odd[s] += cluster_odd[pick]
        current[s] = after[s]
    return out


def allocate(
    cluster_hours: np.ndarray,
    cluster_odd: np.ndarray,
    ratios: np.ndarray,
    target: np.ndarray,
    *,
    seed: int = 0,
    restarts: int = 20,
    growth: Growth | None = None,
    progress: bool = True,
) -> Allocation:
    """Best of ``restarts`` greedy passes (seeds ``[seed, r]``), by :func:`objective`."""
    growth = growth or Growth()
    best: tuple[float, int, np.ndarray] | None = None
    objectives = []
    for r in tqdm(range(restarts), desc="allocate restarts", unit="restart", disable=not progress):
        split = grow(cluster_hours, cluster_odd, ratios, target, np.random.default_rng([seed, r]), growth)
        obj = objective(split, cluster_hours, cluster_odd, ratios, target, growth.weight)
        objectives.append(obj)
        if best is None or obj < best[0]:
            best = (obj, r, split)
    assert best is not None
    log.info("allocation: best objective %.4f (restart %d of %d)", best[0], best[1], restarts)
    return Allocation(split=best[2], objective=best[0], seed=best[1], objectives=objectives)


def degenerate(
    split_hours: np.ndarray, ratios: np.ndarray, cluster_hours: np.ndarray, tolerance: float
) -> list[str]:
    """Why an allocation is not the split asked for, one phrase each (empty: it is): the largest cluster
    holds more than the train share (no leak-free split can reach the targets), or a split falls short of
    its target share by more than ``tolerance`` of it (an empty split included). ``split_hours`` and
    ``ratios`` are in train, val, test order."""
    total = float(cluster_hours.sum())
    if total <= 0:
        return ["the pool holds no hours"]
    problems = []
    largest = int(np.argmax(cluster_hours))
    if cluster_hours[largest] > ratios[0] * total:
        problems.append(
            f"the largest cluster ({largest}) holds {cluster_hours[largest] / total:.2%} of the hours, more "
            f"than the train share of {ratios[0]:.0%}"
        )
    share = split_hours / total
    short = [k for k in range(len(ratios)) if share[k] < (1.0 - tolerance) * ratios[k]]
    if short:
        problems.append(f"{len(short)} split(s) short of their target by more than {tolerance:.0%} of it")
    return problems
