"""The cumulative training ladder: nested training splits at powers of two, ODD-balanced at every size.

``ladder.granularity: cluster`` (the default, the paper's appendix): the ladder is grown from the train
split's session clusters by the split's own procedure (:mod:`e2e_scale.geo.allocation`): clusters are drawn
at random from the smallest ``pool_share`` of the remaining ones and each goes to the rung *increment*
(rung k minus rung k-1, or none: left out) that improves the sum of the rungs' fits most, where rung k
holds every increment up to k, so rungs nest by construction. A rung's fit is the split's
``|h - S| / S + weight * mean TV`` plus a steep penalty for an hour error beyond ``ladder.tolerance``, so a
rung is held within the tolerance wherever the clusters allow it. A greedy pass commits early, so each
pass ends with a local search (:func:`refine_ladder`): the single move of one cluster to another increment
(or out) that lowers the sum of fits most, repeated while one does. Clusters are indivisible and the small
rungs are small against them (the paper's "challenging" small splits): the size each rung reaches is
stated beside its nominal size, never hidden. Best of ``ladder.restarts`` passes.

The other selection units (``segment``, the former default, and ``session``): ``segment`` cuts every train
session into contiguous segments of ``ladder.segment_minutes`` (the last one shorter); ``session`` uses
whole sessions. The units of the train pool are put in one order, greedily: each next unit is the one,
among ``ladder.candidates`` drawn at random from the remaining ones, that brings the running ODD mix
closest to the target (mean TV distance). Rung S is the shortest prefix of that order holding S hours,
with its last unit cut to a contiguous prefix of states so the rung holds S hours to within one state.
Prefixes of one order nest by
construction: rung S is contained in rung 2S, state for state.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.geo import allocation
from e2e_scale.geo.odd import LAYOUT, odd_hours

RUNGS_DIR = "rungs"
LADDER_TABLE = "ladder.parquet"


def rung_name(hours: float) -> str:
    """'16h', '0.125h': the name a rung has in ``dataset=<name>`` and in the artifact."""
    return f"{hours:g}h"


def ladder_sizes(min_hours: float, max_hours: float) -> list[float]:
    """min_hours * 2^k up to max_hours; both ends must be on the ladder."""
    if not 0 < min_hours <= max_hours:
        raise UserError(
            f"ladder: need 0 < ladder.min_hours <= ladder.max_hours (got {min_hours}, {max_hours})"
        )
    k = math.log2(max_hours / min_hours)
    if abs(k - round(k)) > 1e-9:
        raise UserError(
            f"ladder.max_hours={max_hours} is not ladder.min_hours={min_hours} times a power of two"
        )
    return [min_hours * 2**i for i in range(round(k) + 1)]


def check_dataset(name: str | None, sizes: Sequence[float]) -> str | None:
    """The selected rung name, or a one-line UserError listing the names this ladder has."""
    if name is None:
        return None
    names = [rung_name(s) for s in sizes]
    if str(name) not in names:
        raise UserError(f"dataset={name} is not a rung of this ladder; sizes: {', '.join(names)}")
    return str(name)


@dataclass(frozen=True)
class Units:
    """Selection units over a state table sorted by session and time (state ranges are [start, end))."""

    session: np.ndarray  # session code per unit
    start: np.ndarray  # global state index of the first state
    end: np.ndarray  # one past the last state
    hours: np.ndarray
    odd: np.ndarray  # (n_units, columns) hours


def make_units(
    session: np.ndarray, weights_s: np.ndarray, codes: np.ndarray, segment_s: float | None
) -> Units:
    """Cut sessions into contiguous segments of ``segment_s`` seconds (None: one unit per session)."""
    n = len(session)
    new_session = np.ones(n, dtype=bool)
    new_session[1:] = session[1:] != session[:-1]
    sess_start = np.flatnonzero(new_session)
    sess_id = np.cumsum(new_session) - 1
    if segment_s is None:
        unit = sess_id
    else:
        csum = np.cumsum(weights_s) - weights_s  # time before each state, global
        within = csum - csum[sess_start][sess_id]
        piece = np.floor(within / segment_s).astype(np.int64)
        boundary = new_session.copy()
        boundary[1:] |= piece[1:] != piece[:-1]
        unit = np.cumsum(boundary) - 1
    starts = np.flatnonzero(np.r_[True, unit[1:] != unit[:-1]])
    ends = np.r_[starts[1:], n]
    hours = np.bincount(unit, weights=weights_s) / 3600.0
    odd = odd_hours(unit, len(starts), codes, weights_s)
    return Units(session[starts], starts, ends, hours, odd)


def order_units(
    units: Units, target: np.ndarray, until_hours: float, candidates: int, rng: np.random.Generator
) -> np.ndarray:
    """Unit indices in selection order, until the running total reaches ``until_hours`` (or the pool ends)."""
    n = len(units.hours)
    perm = rng.permutation(n)
    window = list(perm[:candidates])
    nxt = min(candidates, n)
    starts = LAYOUT.starts
    sizes = np.array([len(c) for c in LAYOUT.categories])
    total = np.zeros(units.odd.shape[1])
    hours = 0.0
    order = []
    while window and hours < until_hours:
        cand = np.asarray(window)
        mix = total[None, :] + units.odd[cand]
        tot = np.add.reduceat(mix, starts, axis=1)
        shares = mix / np.repeat(np.where(tot > 0, tot, 1.0), sizes, axis=1)
        tv = 0.5 * np.add.reduceat(np.abs(shares - target), starts, axis=1).mean(axis=1)
        j = int(np.argmin(tv))
        u = window[j]
        order.append(u)
        total += units.odd[u]
        hours += units.hours[u]
        if nxt < n:
            window[j] = perm[nxt]
            nxt += 1
        else:
            window.pop(j)
    return np.asarray(order, dtype=np.int64)


@dataclass(frozen=True)
class Rung:
    name: str
    nominal_hours: float
    hours: float
    table: pd.DataFrame  # one row per unit: session code, start/end global state, hours
    odd: np.ndarray  # (columns,) hours


def cut_rungs(
    units: Units,
    order: np.ndarray,
    sizes: Sequence[float],
    session: np.ndarray,
    weights_s: np.ndarray,
    codes: np.ndarray,
) -> list[Rung]:
    """Each rung: the prefix of ``order`` holding its size, the last unit cut to a prefix of its states."""
    cum = np.cumsum(units.hours[order])
    rungs = []
    for size in sizes:
        k = int(np.searchsorted(cum, size - 1e-12))  # units order[:k] fully, order[k] partly or fully
        if k >= len(order):
            raise UserError(
                f"ladder needs {size:g} h but the train pool holds {cum[-1] if len(cum) else 0:.3f} h"
            )
        chosen = order[: k + 1]
        start = units.start[chosen].copy()
        end = units.end[chosen].copy()
        need_s = (size - (cum[k - 1] if k else 0.0)) * 3600.0
        last = order[k]
        w = np.cumsum(weights_s[units.start[last] : units.end[last]])
        cut = int(np.searchsorted(w, need_s - 1e-9)) + 1  # states kept so their time covers need_s
        end[-1] = units.start[last] + min(cut, units.end[last] - units.start[last])
        hours = units.hours[chosen].copy()
        hours[-1] = weights_s[start[-1] : end[-1]].sum() / 3600.0
        odd = (
            units.odd[chosen[:-1]].sum(axis=0)
            + odd_hours(
                np.zeros(end[-1] - start[-1], dtype=np.int64),
                1,
                codes[start[-1] : end[-1]],
                weights_s[start[-1] : end[-1]],
            )[0]
        )
        table = pd.DataFrame(
            {"unit": chosen, "session": session[start], "start": start, "end": end, "hours": hours}
        )
        rungs.append(Rung(rung_name(size), float(size), float(hours.sum()), table, odd))
    return rungs


#: rung fit penalty per unit of relative hour error beyond the tolerance: hours first, then the ODD mix
OVER_TOLERANCE_PENALTY = 100.0


@dataclass(frozen=True)
class ClusterLadder:
    """Where each cluster enters the ladder: ``first_rung[c]`` = index of the smallest rung holding
    cluster ``c`` (``len(sizes)``: in none). ``hours``/``odd`` are each rung's totals."""

    first_rung: np.ndarray
    hours: np.ndarray  # (rungs,)
    odd: np.ndarray  # (rungs, columns)
    objective: float
    restart: int


@dataclass(frozen=True)
class RungFit:
    """Fit of nested rungs of sizes ``goal``: the split's f_s plus a steep penalty beyond the tolerance."""

    goal: np.ndarray  # (rungs,) nominal hours
    target: np.ndarray
    weight: float
    tolerance: float

    def __call__(self, hours: np.ndarray, odd: np.ndarray) -> np.ndarray:
        """Fit per row; rows cycle through the rungs (``hours`` may hold several ladders, rung-major)."""
        goal = np.resize(self.goal, len(hours))
        err = np.abs(hours - goal) / goal
        over = OVER_TOLERANCE_PENALTY * np.maximum(err - self.tolerance, 0.0)
        return err + over + self.weight * allocation.mean_tv(odd, self.target)


def grow_ladder(
    cluster_hours: np.ndarray,
    cluster_odd: np.ndarray,
    fit: RungFit,
    rng: np.random.Generator,
    growth: allocation.Growth,
) -> np.ndarray:
    """One randomised pass: the first rung of every cluster (``len(fit.goal)``: left out)."""
    k = len(fit.goal)
    increment = np.diff(np.r_[0.0, fit.goal])
    hours = np.zeros(k)
    odd = np.zeros((k, cluster_odd.shape[1]))
    current = fit(hours, odd)
    out = np.full(len(cluster_hours), k, dtype=np.int64)
    for c in allocation.draw_order(cluster_hours, rng, growth.pool_share):
        after = fit(hours + cluster_hours[c], odd + cluster_odd[c])
        # entering at rung j changes the fit of every rung from j on
        gain = -np.cumsum((after - current)[::-1])[::-1]
        gain = np.where(cluster_hours[c] <= (1.0 + growth.oversize) * increment, gain, -np.inf)
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            continue  # no rung gets better with it: it stays out of the ladder (for now and for good)
        out[c] = j
        hours[j:] += cluster_hours[c]
        odd[j:] += cluster_odd[c]
        current[j:] = after[j:]
    return out


#: local search after each growth pass: at most this many moves or exchanges [count]
MAX_MOVES = 500
#: exchange candidates per rung outside the tolerance: clusters of the rung x nearest outsiders [count]
SWAP_CLUSTERS, SWAP_NEIGHBOURS = 512, 2


@dataclass
class _Search:
    """The state of the local search: where each cluster enters, and the rungs' totals."""

    hours_c: np.ndarray  # (clusters,)
    odd_c: np.ndarray  # (clusters, columns)
    fit: RungFit
    first: np.ndarray  # (clusters,) entry rung, len(goal): out

    def totals(self) -> tuple[np.ndarray, np.ndarray]:
        member = self.first[None, :] <= np.arange(len(self.fit.goal))[:, None]
        return member @ self.hours_c, member @ self.odd_c

    def move_deltas(self) -> np.ndarray:
        """(clusters, rungs + 1): change of the sum of fits when cluster c enters at rung j instead."""
        hours, odd = self.totals()
        now, k, n = self.fit(hours, odd), len(hours), len(self.hours_c)
        out = np.empty((n, k + 1))
        for lo in range(0, n, 4096):  # chunks bound the (chunk, rungs, columns) temporaries
            c = slice(lo, min(lo + 4096, n))
            first = self.first[c]
            m = len(first)
            sign = np.where(first[:, None] <= np.arange(k)[None, :], -1.0, 1.0)  # in rung k: leaves it
            h = hours[None, :] + sign * self.hours_c[c, None]
            o = odd[None, :, :] + sign[:, :, None] * self.odd_c[c, None, :]
            change = np.cumsum(self.fit(h.ravel(), o.reshape(m * k, -1)).reshape(m, k) - now, axis=1)
            change = np.concatenate([np.zeros((m, 1)), change], axis=1)
            # entering at j changes the rungs between j and the current entry: a prefix-sum difference
            cur = change[np.arange(m), first][:, None]
            out[c] = np.where(np.arange(k + 1)[None, :] < first[:, None], cur - change, change - cur)
        return out

    def best_swap(self) -> tuple[float, int, int]:
        """The best exchange of a cluster ``a`` of a rung outside the tolerance with a cluster ``b`` that
        enters later (or never) and is about the rung's missing hours larger: (change of the fit, a, b)."""
        hours, odd = self.totals()
        goal, first, k = self.fit.goal, self.first, len(hours)
        pairs = []
        for r in np.flatnonzero(np.abs(hours / goal - 1.0) > self.fit.tolerance):
            inside = np.flatnonzero(first <= r)[:SWAP_CLUSTERS]
            outside = np.flatnonzero(first > r)
            if not len(inside) or not len(outside):
                continue
            outside = outside[np.argsort(self.hours_c[outside], kind="stable")]
            at = np.searchsorted(self.hours_c[outside], self.hours_c[inside] + (goal[r] - hours[r]))
            for d in range(-SWAP_NEIGHBOURS, SWAP_NEIGHBOURS):
                pairs.append(np.column_stack([inside, outside[np.clip(at + d, 0, len(outside) - 1)]]))
        if not pairs:
            return 0.0, -1, -1
        a, b = np.unique(np.concatenate(pairs), axis=0).T
        # the rungs from a's entry up to b's entry lose a and gain b
        span = (first[a, None] <= np.arange(k)[None, :]) & (np.arange(k)[None, :] < first[b, None])
        h = hours[None, :] + span * (self.hours_c[b] - self.hours_c[a])[:, None]
        o = odd[None, :, :] + span[:, :, None] * (self.odd_c[b] - self.odd_c[a])[:, None, :]
        m = len(a)
        change = (self.fit(h.ravel(), o.reshape(m * k, -1)).reshape(m, k) - self.fit(hours, odd)).sum(axis=1)
        best = int(np.argmin(change))
        return float(change[best]), int(a[best]), int(b[best])


def refine_ladder(
    first: np.ndarray, cluster_hours: np.ndarray, cluster_odd: np.ndarray, fit: RungFit
) -> np.ndarray:
    """Local search after a growth pass: the best single move (one cluster to another rung increment, or
    out) or exchange (a cluster of a rung outside the tolerance for a later one of about the missing size),
    while one lowers the sum of fits."""
    state = _Search(cluster_hours, cluster_odd, fit, first.copy())
    for _ in range(MAX_MOVES):
        delta = state.move_deltas()
        c, j = np.unravel_index(int(np.argmin(delta)), delta.shape)
        swap, a, b = state.best_swap()
        if min(delta[c, j], swap) >= -1e-12:
            break
        if delta[c, j] <= swap:
            state.first[c] = j
        else:
            state.first[a], state.first[b] = state.first[b], state.first[a]
    return state.first


def cluster_ladder(
    clusters: pd.DataFrame,
    sizes: Sequence[float],
    target: np.ndarray,
    *,
    seed: int = 0,
    restarts: int = 20,
    growth: allocation.Growth | None = None,
    tolerance: float = 0.01,
) -> ClusterLadder:
    """Grow nested rungs of ``sizes`` hours from whole clusters, best of ``restarts`` passes.

    ``clusters``: one row per train cluster with ``hours`` and the ODD hours in ``LAYOUT.columns``.
    """
    growth = growth or allocation.Growth()
    hours = clusters["hours"].to_numpy(float)
    odd = clusters[LAYOUT.columns].to_numpy(float)
    fit = RungFit(np.asarray(sizes, float), target, growth.weight, tolerance)
    best: ClusterLadder | None = None
    for r in range(restarts):
        first = grow_ladder(hours, odd, fit, np.random.default_rng([seed, 11, r]), growth)
        state = _Search(hours, odd, fit, refine_ladder(first, hours, odd, fit))
        r_hours, r_odd = state.totals()
        obj = float(fit(r_hours, r_odd).sum())
        if best is None or obj < best.objective:
            best = ClusterLadder(state.first, r_hours, r_odd, obj, r)
    assert best is not None
    return best


def cluster_rungs(
    units: Units, unit_cluster: np.ndarray, grown: ClusterLadder, sizes: Sequence[float]
) -> list[Rung]:
    """The rungs of a grown cluster ladder as whole-session units (``units`` from ``make_units(.., None)``,
    ``unit_cluster``: the cluster index of each unit's session)."""
    rungs = []
    for k, size in enumerate(sizes):
        chosen = np.flatnonzero(grown.first_rung[unit_cluster] <= k)
        table = pd.DataFrame(
            {
                "unit": chosen,
                "session": units.session[chosen],
                "start": units.start[chosen],
                "end": units.end[chosen],
                "hours": units.hours[chosen],
            }
        )
        odd = units.odd[chosen].sum(axis=0)
        rungs.append(Rung(rung_name(size), float(size), float(units.hours[chosen].sum()), table, odd))
    return rungs


def grow_cluster_rungs(
    units: Units, cluster_of_unit: np.ndarray, sizes: Sequence[float], target: np.ndarray, **options: Any
) -> list[Rung]:
    """The cluster ladder of whole-session ``units`` (``make_units(.., None)``) whose sessions belong to
    clusters ``cluster_of_unit`` (any labels); ``options``: the keywords of :func:`cluster_ladder`."""
    code, ids = pd.factorize(np.asarray(cluster_of_unit), sort=True)
    per_cluster = np.zeros((len(ids), units.odd.shape[1]))
    np.add.at(per_cluster, code, units.odd)
    table = pd.DataFrame(per_cluster, columns=LAYOUT.columns)
    table.insert(0, "hours", np.bincount(code, weights=units.hours, minlength=len(ids)))
    grown = cluster_ladder(table, sizes, target, **options)
    return cluster_rungs(units, code, grown, sizes)


def load_rung(artifact_path: Path, name: str) -> pd.DataFrame:
    """The segments of one rung of a finished make-splits artifact (session_id, start/end state, hours).

    ``start_state``/``end_state`` are ``ego_states.state_index`` values, end exclusive.
    """
    path = Path(artifact_path) / RUNGS_DIR / f"{name}.parquet"
    if not path.is_file():
        names = json.loads((Path(artifact_path) / "manifest.json").read_text())["summary"]["rungs"]
        raise UserError(f"dataset={name} is not a rung of {artifact_path}; sizes: {', '.join(names)}")
    return pd.read_parquet(path)
