"""A curated rung for the plan's held-out test: whole train-pool clusters richest in one action type first.

The plan-data model says an action type's error follows that action's own hours. The test trains a rung of
``hours`` made of the clusters richest in turns (say) against the natural-mix rung of the same hours, with
more than one seed, and asks whether turning FDE follows the turn hours (the curated rung's law value at
``turn hours / pool turn share``) or the total (the law at ``hours``). Both rungs come from the train pool
only, so they stay as geographically disjoint from val and test as the split made them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.laws.plan import Law, cluster_mix


def curated_rung(sessions: pd.DataFrame, labels: pd.DataFrame, scenario: str, hours: float) -> pd.DataFrame:
    """The train sessions of the clusters richest in ``scenario``, whole clusters in that order and whole
    sessions of the last one, until ``hours`` [h]. Columns session_id, cluster, hours, ``scenario`` hours
    (split's sessions: session_id, cluster, split, hours; label's: session_id, status, action)."""
    train = sessions[sessions["split"] == "train"]
    per_session = cluster_mix(labels, train.assign(cluster=train["session_id"]), [scenario])
    per_session = per_session.rename(columns={"cluster": "session_id"})
    table = train[["session_id", "cluster", "hours"]].merge(
        per_session[["session_id", scenario]], on="session_id"
    )
    by_cluster = table.groupby("cluster")[["hours", scenario]].sum()
    order = (by_cluster[scenario] / by_cluster["hours"]).sort_values(ascending=False, kind="stable").index
    if float(table["hours"].sum()) < hours:
        raise UserError(f"curated rung of {hours:g} h: the train pool holds {table['hours'].sum():.4g} h")
    rank = {k: i for i, k in enumerate(order)}
    # within a cluster, the sessions richest in the action first, so a cut last cluster stays rich too
    table = table.assign(
        _rank=table["cluster"].map(rank), _share=table[scenario] / table["hours"].where(table["hours"] > 0)
    )
    table = table.sort_values(["_rank", "_share"], ascending=[True, False], kind="stable")
    before = table["hours"].cumsum() - table["hours"]
    chosen = table[before < hours - 1e-12]
    return chosen.drop(columns=["_rank", "_share"]).reset_index(drop=True)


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
