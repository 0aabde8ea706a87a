"""A curated rung for the plan's held-out test: whole train-pool clusters richest in one action type first.

The plan-data model says an action type's error follows that action's own hours. The test trains a rung of
``hours`` made of the clusters richest in turns (say) against the natural-mix rung of the same hours, with
more than one seed, and asks whether turning FDE follows the turn hours (the law at ``turn hours / pool turn
share``) or the total (the law at ``hours``). Both rungs come from the train pool only, so they stay as
geographically disjoint from val and test as the split made them. A curated rung is named
``<rung>-<scenario>`` (``4h-turning``): the natural rung whose hours it matches and the action it is rich in.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.laws.plan import SCENARIO_ACTIONS, Law, cluster_mix

if TYPE_CHECKING:
    from e2e_scale.geo import ladder

log = logging.getLogger(__name__)

#: between the natural rung's name and the action type in a curated rung's name
SEPARATOR = "-"


def curated_name(rung: str, scenario: str) -> str:
    """'4h-turning': the curated rung of ``scenario`` matching the natural rung ``rung``."""
    return f"{rung}{SEPARATOR}{scenario}"


def parse_curated(name: str | None) -> tuple[str, str] | None:
    """(natural rung, scenario) of a curated rung's name, None for any other name."""
    if not name or SEPARATOR not in str(name):
        return None
    rung, scenario = str(name).split(SEPARATOR, 1)
    try:
        float(rung.removesuffix("h"))
    except ValueError:
        return None
    return (rung, scenario) if rung.endswith("h") else None


def base_rung(name: str | None) -> str | None:
    """The natural rung a dataset name trains with the schedule of: itself, or a curated rung's rung."""
    parsed = parse_curated(name)
    return parsed[0] if parsed else name


def check_scenario(scenario: str, where: str) -> None:
    if scenario not in SCENARIO_ACTIONS:
        raise UserError(f"{where}: unknown action type '{scenario}'; choose {', '.join(SCENARIO_ACTIONS)}")


def curated_rung(sessions: pd.DataFrame, labels: pd.DataFrame, scenario: str, hours: float) -> pd.DataFrame:
    """The train sessions of the clusters richest in ``scenario``, whole clusters in that order and whole
    sessions of the last one, as close to ``hours`` [h] as whole sessions allow. Columns session_id,
    cluster, hours, ``scenario`` hours (split's sessions: session_id, cluster, split, hours; label's:
    session_id, status, action)."""
    check_scenario(scenario, "curated rung")
    train = sessions[sessions["split"] == "train"]
    per_session = cluster_mix(labels, train.assign(cluster=train["session_id"]), [scenario])
    per_session = per_session.rename(columns={"cluster": "session_id"})
    table = train[["session_id", "cluster", "hours"]].merge(
        per_session[["session_id", scenario]], on="session_id"
    )
    if float(table["hours"].sum()) < hours:
        raise UserError(f"curated rung of {hours:g} h: the train pool holds {table['hours'].sum():.4g} h")
    by_cluster = table.groupby("cluster")[["hours", scenario]].sum()
    order = (by_cluster[scenario] / by_cluster["hours"]).sort_values(ascending=False, kind="stable").index
    rank = {k: i for i, k in enumerate(order)}
    # within a cluster, the sessions richest in the action first, so a cut last cluster stays rich too
    table = table.assign(
        _rank=table["cluster"].map(rank), _share=table[scenario] / table["hours"].where(table["hours"] > 0)
    )
    table = table.sort_values(["_rank", "_share"], ascending=[True, False], kind="stable")
    after = table["hours"].cumsum().to_numpy()
    before = after - table["hours"].to_numpy()
    # every session wholly below the size, and the one crossing it where keeping it comes closer
    keep = (after <= hours + 1e-12) | ((before < hours - 1e-12) & (after - hours <= hours - before))
    return table[keep].drop(columns=["_rank", "_share"]).reset_index(drop=True)


def curated_segments(
    train: pd.DataFrame,
    code: pd.Index,
    labels: pd.DataFrame,
    whole: ladder.Units,
    state_index: np.ndarray | Sequence[int],
    natural: ladder.Rung,
    rung: str,
    scenario: str,
) -> tuple[pd.DataFrame, dict]:
    """The segments (whole sessions) of the curated rung of ``scenario`` matching ``natural`` (a rung of
    :mod:`e2e_scale.geo.ladder`) in hours, and its description: hours and the action's hours against the
    natural rung's and the pool's. ``train``: the split's train sessions (session code = row); ``whole``:
    one unit per session; ``state_index``: ``ego_states.state_index`` at a unit's global state positions."""
    unit_of = pd.Series(np.arange(len(whole.session)), index=whole.session)  # one unit per session
    pool = train.assign(hours=whole.hours[unit_of.reindex(np.arange(len(train))).to_numpy()])
    chosen = curated_rung(pool, labels, scenario, float(natural.hours))
    u = unit_of.reindex(code.get_indexer(chosen["session_id"])).to_numpy()
    seg = pd.DataFrame(
        {
            "session_id": chosen["session_id"].to_numpy(),
            "cluster": chosen["cluster"].to_numpy(),
            "start_state": state_index[whole.start[u]].astype(np.int32),
            "end_state": (state_index[whole.end[u] - 1] + 1).astype(np.int32),
            "hours": whole.hours[u],
        }
    )
    per_session = cluster_mix(labels, pool.assign(cluster=pool["session_id"]), [scenario])
    share = (per_session[scenario] / per_session["hours"].where(per_session["hours"] > 0)).fillna(0.0)
    share.index = per_session["cluster"]
    nat = natural.table
    nat_hours = nat["hours"].to_numpy()
    nat_action = float((nat_hours * share.reindex(code[nat["session"].to_numpy()]).fillna(0.0)).sum())
    hours, action = float(seg["hours"].sum()), float(chosen[scenario].sum())
    pool_share = float(per_session[scenario].sum() / per_session["hours"].sum())
    name = curated_name(rung, scenario)
    info = {
        "name": name,
        "rung": rung,
        "scenario": scenario,
        "nominal_hours": natural.nominal_hours,
        "hours": round(hours, 6),
        "natural_hours": round(float(natural.hours), 6),
        "action_hours": round(action, 6),
        "natural_action_hours": round(nat_action, 6),
        "action_share": round(action / hours, 4) if hours else 0.0,
        "natural_action_share": round(nat_action / float(natural.hours), 4) if natural.hours else 0.0,
        "pool_action_share": round(pool_share, 4),
        "segments": len(seg),
        "sessions": int(seg["session_id"].nunique()),
        "clusters": int(seg["cluster"].nunique()),
    }
    log.info(
        "curated rung %s: %.4f h (%s %.1f%%, %.1f%% in %s, %.1f%% in the pool), %d clusters",
        name,
        hours,
        scenario,
        100 * info["action_share"],
        100 * info["natural_action_share"],
        rung,
        100 * pool_share,
        info["clusters"],
    )
    return seg, info


def rung_predictions(law: Law, rung_hours: float, action_hours: float, pool_share: float) -> dict[str, float]:
    """The action's error on a rung of ``rung_hours`` holding ``action_hours`` of it, under the plan's
    model (its own hours: the law at ``action_hours / pool_share``) and under the total-hours model."""
    return {
        "own_hours": float(law.predict(action_hours / pool_share)[0]),
        "total_hours": float(law.predict(rung_hours)[0]),
    }


def prediction_error(measured: np.ndarray, predicted: float) -> dict[str, float]:
    """Relative error of a prediction against the seeds' measurements, and whether it lies within their
    range (min to max over seeds)."""
    m = np.asarray(measured, float)
    return {
        "mean": float(m.mean()),
        "relative_error": float(predicted / m.mean() - 1.0),
        "within_seeds": bool(m.min() <= predicted <= m.max()),
    }


@dataclass(frozen=True)
class Measured:
    """One rung's test metric over seeds: each seed's value and its test-set interval (lo, hi)."""

    values: np.ndarray  # (seeds,) [m]
    lo: np.ndarray  # (seeds,) lower ends of each seed's interval; NaN: none [m]
    hi: np.ndarray  # (seeds,) upper ends [m]

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    def interval(self) -> tuple[float, float]:
        """The measured interval: the lowest seed's lower end to the highest seed's upper end (the seeds'
        range where no seed has an interval)."""
        lo = np.where(np.isfinite(self.lo), self.lo, self.values)
        hi = np.where(np.isfinite(self.hi), self.hi, self.values)
        return float(np.min(lo)), float(np.max(hi))


@dataclass(frozen=True)
class Verdict:
    """Which model the curated rung's measurement follows, and what the plan does about it."""

    follows: str  # own_hours | total_hours | undecided (both models predict the same)
    within: bool  # the plan's (own-hours) prediction lies in the measured interval
    holds: bool  # the curated plan may be used: own hours closer and within the interval
    prediction_error: float  # the plan's prediction / measured mean - 1 [fraction]
    line: str  # the plain-language line of plan.md and the report


def verdict(
    scenario: str, rung: str, predicted: dict[str, float], curated: Measured, tolerance: float = 1e-9
) -> Verdict:
    """Whether ``scenario``'s error on the curated rung follows its own hours or the total hours.

    ``predicted``: the curated rung's ``own_hours`` and ``total_hours`` predictions [m]. A model the
    measured interval excludes is rejected: the error follows the one model left inside the interval;
    where both lie inside, the measurement cannot tell them apart (undecided), and where neither does, it
    follows the closer one, outside its interval (a miss). The curated plan holds only where the
    own-hours model is the one inside; otherwise the plan falls back to the natural mix."""
    own, total, m = float(predicted["own_hours"]), float(predicted["total_hours"]), curated.mean
    lo, hi = curated.interval()
    own_in, total_in = bool(lo <= own <= hi), bool(lo <= total <= hi)
    if abs(own - total) <= tolerance * max(abs(own), 1.0) or (own_in and total_in):
        follows = "undecided"
    elif own_in or total_in:
        follows = "own_hours" if own_in else "total_hours"
    else:
        follows = "own_hours" if abs(own - m) < abs(total - m) else "total_hours"
    within = own_in
    holds = follows == "own_hours" and within
    err = own / m - 1.0 if m else math.nan
    seeds = len(curated.values)
    measured = (
        f"{scenario} FDE on the curated rung {curated_name(rung, scenario)} measured {m:.3g} m "
        f"[{lo:.3g}, {hi:.3g}] over {seeds} seed(s); the plan's model (own hours) predicted {own:.3g} m "
        f"({err:+.1%}), the total-hours model {total:.3g} m"
    )
    if holds:
        line = f"The assumption held: {measured}. The curated hours are the plan's."
    elif follows == "own_hours":
        line = (
            f"The assumption missed: {measured}; own hours came closer but outside the measured interval. "
            "The plan falls back to the natural mix."
        )
    elif follows == "total_hours":
        inside = "inside" if total_in else "closer, though outside"
        line = (
            f"The assumption failed: {measured}; the error followed the total hours ({inside} the measured "
            "interval). The plan falls back to the natural mix."
        )
    else:
        line = (
            f"The test could not decide: {measured}; both predictions lie within the measured interval "
            f"(or agree), so the measurement cannot tell the models apart. The plan falls back to the "
            "natural mix."
        )
    return Verdict(follows, within, holds, float(err), line)
