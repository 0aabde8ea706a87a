"""From per-action scaling laws to a data-collection plan: how many more hours, of which composition.

The model: an action type's error depends on that action's own hours. Each law ``L_a(x)`` was fitted
against total hours ``x`` at the train pool's natural mix, where action ``a`` holds the share ``s_a``; its
error at ``h`` hours of that action is then ``L_a(h / s_a)``. A target ``t_a`` (e.g. -0.05: 5 % lower than
the law's value at the current hours ``x0``) needs ``x*_a = L_a^-1((1 + t_a) L_a(x0))`` hours at the
natural mix, that is ``d_a = s_a (x*_a - x0)`` more hours of action ``a``.

* Natural-mix plan: ``H = max_a (x*_a - x0)`` more hours at the pool's mix.
* Curated plan: more hours "like cluster k" (cluster k's composition ``c_ka``, action hours per hour),
  ``h_k >= 0`` and at most ``cap_k``, minimising ``sum_k h_k`` subject to ``sum_k c_ka h_k >= d_a``
  (a linear programme, ``scipy.optimize.linprog``; one target alone is a fractional knapsack).

Intervals come from the laws' bootstrap replicates: every replicate is inverted at its own current value
(the target is relative) and planned again; percentiles of the replicates' hours are the interval.
Arrays and DataFrames in, arrays and DataFrames out: no Hydra, no disk.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.laws import estimators
from e2e_scale.laws.bootstrap import interval

log = logging.getLogger(__name__)

#: scenario name (as fit-laws' tables name it) -> the label contract's actions it holds
SCENARIO_ACTIONS: dict[str, tuple[str, ...]] = {
    "lane_keeping": ("lane_keep",),
    "lane_change": ("lane_change_left", "lane_change_right"),
    "lane_change_left": ("lane_change_left",),
    "lane_change_right": ("lane_change_right",),
    "turning": ("turn",),
}


@dataclass(frozen=True)
class Law:
    """One action type's fitted law: estimator, optimiser-space parameters, bootstrap replicates."""

    scenario: str
    estimator: str
    theta: np.ndarray  # (p,) optimiser space (estimators.Estimator.theta)
    replicates: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (B, p); B = 0: no interval
    normaliser: float = 1.0  # the law was fitted to the metric divided by this [metric unit]

    @property
    def est(self) -> estimators.Estimator:
        return estimators.get(self.estimator)

    def predict(self, hours: float | np.ndarray) -> np.ndarray:
        """The metric at ``hours`` total hours of the natural mix [metric unit]."""
        return self.est.predict(self.theta, np.atleast_1d(np.asarray(hours, float))) * self.normaliser

    def floor(self) -> float:
        """What the law approaches with unlimited data (eps_inf for M2/M4) [metric unit]."""
        return float(self.est.floor(self.theta)) * self.normaliser

    def required_hours(self, target: float, x0: float) -> tuple[float, np.ndarray]:
        """Total hours where the law is ``(1 + target)`` times its value at ``x0``: the point estimate and
        one value per replicate (inf where a replicate never gets there)."""
        est = self.est
        y0 = est.predict(self.theta, np.array([x0]))
        point = float(est.invert(self.theta, (1.0 + target) * y0)[0])
        if self.replicates.size == 0:
            return point, np.empty(0)
        y0b = est.predict(self.replicates, np.array([x0]))  # (B, 1)
        reps = est.invert(self.replicates, (1.0 + target) * y0b)[:, 0]
        return point, np.where(np.isfinite(reps), reps, np.inf)


def parse_target(name: str, value: object) -> float:
    """A target as a fraction: -0.05, or the string "-5%"; it must lie in (-1, 0) (an error reduction)."""
    try:
        text = str(value).strip()
        frac = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    except ValueError:
        raise UserError(
            f"plan_data.targets.{name}={value!r}: not a number; give a fraction (-0.05) or a percentage (-5%)"
        ) from None
    if not -1.0 < frac < 0.0:
        raise UserError(
            f"plan_data.targets.{name}={value!r}: a target is a reduction of the error between 0 and -100% "
            "(e.g. -0.05 or -5%)"
        )
    return frac


def laws_from_table(table: pd.DataFrame, group: str | None = None) -> tuple[str, dict[str, Law]]:
    """The laws of one group of a fit-laws table2 (or a laws CSV in that format): one row per scenario
    with ``estimator``, its parameters and ``normaliser``; rows with a ``replicate`` number are that
    scenario's bootstrap replicates. ``group`` None: the first group."""
    if table.empty or not {"scenario", "estimator"} <= set(table.columns):
        raise UserError("laws table: needs columns scenario, estimator and the estimator's parameters")
    df = table.copy()
    if "group" not in df.columns:
        df["group"] = "all"
    groups = list(dict.fromkeys(df["group"].astype(str)))
    chosen = groups[0] if group is None else str(group)
    if chosen not in groups:
        raise UserError(f"plan_data.group={group}: no such group in the laws; groups: {', '.join(groups)}")
    df = df[df["group"].astype(str) == chosen]
    reps = df["replicate"] if "replicate" in df.columns else pd.Series(np.nan, index=df.index)
    laws = {}
    for scenario, rows in df.groupby("scenario", sort=False):
        point = rows[reps.loc[rows.index].isna()]
        if len(point) != 1:
            raise UserError(
                f"laws table: scenario {scenario} needs exactly one row without a replicate number"
            )
        row = point.iloc[0]
        est = estimators.get(str(row["estimator"]))
        missing = [p for p in est.param_names if p not in rows.columns]
        if missing:
            raise UserError(
                f"laws table: scenario {scenario} ({est.name}) lacks parameter column(s) {missing}"
            )
        values = {p: float(row[p]) for p in est.param_names}
        if any(math.isnan(v) for v in values.values()):
            continue  # a law the fit could not make
        replicate_rows = rows[reps.loc[rows.index].notna()]
        thetas = [est.theta({p: float(r[p]) for p in est.param_names}) for _, r in replicate_rows.iterrows()]
        norm = (
            float(row["normaliser"]) if "normaliser" in rows.columns and pd.notna(row["normaliser"]) else 1.0
        )
        laws[str(scenario)] = Law(
            str(scenario),
            est.name,
            est.theta(values),
            np.array(thetas) if thetas else np.empty((0, est.n_params)),
            norm,
        )
    return chosen, laws


def laws_table(laws: Mapping[str, Law], group: str) -> pd.DataFrame:
    """``laws`` as the CSV :func:`laws_from_table` reads: one point row per scenario, then its replicates."""
    rows = []
    for law in laws.values():
        est = law.est
        for b, theta in [(np.nan, law.theta), *enumerate(law.replicates)]:
            rows.append(
                {
                    "group": group,
                    "scenario": law.scenario,
                    "estimator": law.estimator,
                    "normaliser": law.normaliser,
                    "replicate": b,
                    **est.params(theta),
                }
            )
    return pd.DataFrame(rows)


def cluster_mix(labels: pd.DataFrame, sessions: pd.DataFrame, scenarios: list[str]) -> pd.DataFrame:
    """Hours of each scenario in each cluster of the train pool: a session's hours shared out by its
    labelled states' actions (states are evenly spaced in time). Columns ``cluster``, ``hours``, then one
    per scenario [h]. ``labels``: session_id, status, action; ``sessions``: session_id, cluster, split, hours.
    """
    train = sessions[sessions["split"] == "train"][["session_id", "cluster", "hours"]]
    done = labels[labels["status"] == "labelled"]
    share = pd.crosstab(done["session_id"], done["action"], normalize="index")
    share = share.reindex(train["session_id"]).fillna(0.0)
    out = pd.DataFrame({"cluster": train["cluster"].to_numpy(), "hours": train["hours"].to_numpy(float)})
    for sc in scenarios:
        acts = [a for a in SCENARIO_ACTIONS.get(sc, ()) if a in share.columns]
        out[sc] = share[acts].sum(axis=1).to_numpy() * out["hours"].to_numpy() if acts else 0.0
    return out.groupby("cluster", as_index=False).sum()


def greedy_hours(demand: np.ndarray, comp: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """Fewest hours that hold ``demand`` hours of one action, from clusters of composition ``comp`` (K,)
    [action h per h] with capacities ``cap`` (K,) [h, all finite or all inf], best composition first (the
    fractional knapsack's optimum); inf where every cluster's capacity falls short. ``demand`` any shape."""
    demand = np.maximum(np.asarray(demand, float), 0.0)
    order = np.argsort(-comp, kind="stable")
    keep = comp[order] > 0
    comp, cap = comp[order][keep], cap[order][keep]
    if comp.size == 0:
        return np.where(demand > 0, np.inf, 0.0)
    if np.isinf(cap).any():  # unbounded: every hour like the best cluster
        return demand / comp[0]
    gain = np.concatenate([[0.0], np.cumsum(comp * cap)])
    hours = np.concatenate([[0.0], np.cumsum(cap)])
    return np.where(demand > gain[-1] * (1 + 1e-12), np.inf, np.interp(demand, gain, hours))


def curated_lp(demand: np.ndarray, comp: np.ndarray, cap: np.ndarray) -> np.ndarray | None:
    """Hours per cluster (K,) meeting every action's ``demand`` (m,) [h] at the fewest total hours, with
    compositions ``comp`` (K, m) [action h per h] and capacities ``cap`` (K,) [h]; None: infeasible."""
    from scipy.optimize import linprog

    demand = np.maximum(np.asarray(demand, float), 0.0)
    if not np.any(demand > 0):
        return np.zeros(comp.shape[0])
    bounds = [(0.0, None if np.isinf(c) else float(c)) for c in cap]
    res = linprog(np.ones(comp.shape[0]), A_ub=-comp.T, b_ub=-demand, bounds=bounds, method="highs")
    return res.x if res.status == 0 else None


@dataclass
class PlanResult:
    """What :func:`plan` found: per-target rows, per-action gains of the combined plans, plain lines."""

    targets: pd.DataFrame
    gains: pd.DataFrame
    combined: dict[str, object]
    lines: list[str]


def _iv(samples: np.ndarray, level: float) -> tuple[float, float]:
    return interval(samples, level) if samples.size else (math.nan, math.nan)


def _unreachable(name: str, target: float, law: Law, x0: float, unit: str) -> str:
    now = float(law.predict(x0)[0])
    best = law.floor() / now - 1.0
    if (1.0 + target) * now > law.floor():  # above the floor, but the law flattens beyond any finite hours
        return (
            f"plan_data.targets.{name}={target:+.1%}: out of reach: the {name} law ({law.estimator}) falls "
            f"from {now:.4g} {unit} at {x0:,.4g} h towards {law.floor():.4g} {unit} so slowly that the "
            "target "
            "needs more hours than a float holds; choose a smaller reduction"
        )
    return (
        f"plan_data.targets.{name}={target:+.1%}: unreachable below eps_inf: the {name} law "
        f"({law.estimator}) "
        f"levels off at {law.floor():.4g} {unit}, {-best:.1%} below its {now:.4g} {unit} at {x0:,.4g} h; "
        f"choose a target above {best:+.1%}"
    )


def plan(
    laws: Mapping[str, Law],
    targets: Mapping[str, float],
    mix: pd.DataFrame | None,
    x0: float,
    capacity: float | None = None,
    level: float = 0.95,
    unreachable: str = "error",
    unit: str = "m",
    describe: Mapping[object, str] | None = None,
) -> PlanResult:
    """The natural-mix and curated plans for ``targets`` (scenario -> fraction, e.g. -0.05).

    ``mix``: hours per cluster and scenario (:func:`cluster_mix`; None: no cluster composition, the
    curated plan is not made); ``x0``: current total hours [h]; ``capacity``: the most hours collectable
    like one cluster as a multiple of its hours in the pool (None: unbounded); ``unreachable``: ``error``
    raises a one-line UserError for a target below a law's floor or without a law, ``note`` lists it and
    plans the rest.
    """
    if not targets:
        raise UserError("plan_data.targets: no target; give e.g. plan_data.targets.turning=-0.05")
    missing = {}
    for name in targets:
        if name not in SCENARIO_ACTIONS:
            raise UserError(
                f"plan_data.targets.{name}: targets name action types ({', '.join(SCENARIO_ACTIONS)}); the "
                "overall error's hours are fit-laws' extrapolation table"
            )
        if name not in laws:
            missing[name] = f"{name}: no fitted law for it (laws: {', '.join(sorted(laws)) or 'none'})"
            if unreachable == "error":
                raise UserError(f"plan_data.targets.{missing[name]}")
            log.warning("plan_data.targets.%s", missing[name])
    describe = dict(describe or {})
    scen = [s for s in laws if s in SCENARIO_ACTIONS]
    comp = cap = share = None
    if mix is not None:
        mix = mix[mix["hours"] > 0].reset_index(drop=True)
    if mix is not None and len(mix) and all(s in mix.columns for s in scen):
        pool = float(mix["hours"].sum())
        share = {s: float(mix[s].sum()) / pool for s in scen}
        comp = mix[scen].to_numpy(float) / mix["hours"].to_numpy(float)[:, None]  # (K, m)
        cap = (
            np.full(len(mix), np.inf) if capacity is None else float(capacity) * mix["hours"].to_numpy(float)
        )
    rows, lines, reached = [], [], {}
    n_rep = min((laws[s].replicates.shape[0] for s in scen), default=0)  # replicate b of every law
    for name, target in targets.items():
        if name in missing:
            lines.append(missing[name])
            rows.append({"scenario": name, "target": target, "status": "no law"})
            continue
        law = laws[name]
        point, reps = law.required_hours(float(target), x0)
        reps = reps[:n_rep]
        if not math.isfinite(point):
            msg = _unreachable(name, float(target), law, x0, unit)
            if unreachable == "error":
                raise UserError(msg)
            log.warning("%s", msg)
            lines.append(msg.replace("plan_data.targets.", "", 1))
            rows.append({"scenario": name, "target": target, "status": "unreachable", "floor": law.floor()})
            continue
        reached[name] = (point, reps)
        row: dict[str, object] = {
            "scenario": name,
            "target": target,
            "status": "planned",
            "estimator": law.estimator,
            "current_value": float(law.predict(x0)[0]),
            "target_value": (1.0 + target) * float(law.predict(x0)[0]),
            "floor": law.floor(),
            "natural_hours": point - x0,
        }
        row["natural_lo"], row["natural_hi"] = _iv(reps - x0, level)
        if comp is not None and share is not None:
            j = scen.index(name)
            demand = share[name] * (point - x0)
            best = int(np.argmax(comp[:, j]))
            row["curated_hours"] = float(greedy_hours(np.array([demand]), comp[:, j], cap)[0])
            row["curated_lo"], row["curated_hi"] = _iv(
                greedy_hours(share[name] * (reps - x0), comp[:, j], cap), level
            )
            row["best_cluster"] = mix["cluster"].tolist()[best]
            row["best_cluster_share"] = float(comp[best, j])
            row["pool_share"] = share[name]
        rows.append(row)
        lines.append(_line(name, target, row, describe))
    table = pd.DataFrame(rows)
    combined, gains = _combined(laws, reached, scen, comp, cap, share, mix, x0, level, n_rep)
    if combined:
        lines.append(_combined_line(combined, describe))
    return PlanResult(table, gains, combined, lines)


def _combined(
    laws: Mapping[str, Law],
    reached: Mapping[str, tuple[float, np.ndarray]],
    scen: list[str],
    comp: np.ndarray | None,
    cap: np.ndarray | None,
    share: Mapping[str, float] | None,
    mix: pd.DataFrame | None,
    x0: float,
    level: float,
    n_rep: int,
) -> tuple[dict[str, object], pd.DataFrame]:
    """Every reachable target at once: natural hours (the largest), the curated LP and each action's
    expected value and gain under both, with replicate intervals."""
    if not reached:
        return {}, pd.DataFrame()
    nat = max(p for p, _ in reached.values()) - x0
    nat_reps = np.max(np.stack([r for _, r in reached.values()]), axis=0) - x0 if n_rep else np.empty(0)
    out: dict[str, object] = {"natural_hours": nat}
    out["natural_lo"], out["natural_hi"] = _iv(nat_reps, level)
    h = None
    cur_reps: list[np.ndarray | None] = []
    if comp is not None:
        idx = [scen.index(n) for n in reached]
        demand = np.array([share[n] * (reached[n][0] - x0) for n in reached])
        h = curated_lp(demand, comp[:, idx], cap)
        out["curated_hours"] = math.inf if h is None else float(h.sum())
        if h is not None:
            out["clusters"] = {mix["cluster"].tolist()[k]: float(v) for k, v in enumerate(h) if v > 1e-9}
        tot = []
        for b in range(n_rep):
            d = np.array([share[n] * (reached[n][1][b] - x0) for n in reached])
            hb = curated_lp(d, comp[:, idx], cap) if np.all(np.isfinite(d)) else None
            cur_reps.append(hb)
            tot.append(math.inf if hb is None else float(hb.sum()))
        out["curated_lo"], out["curated_hi"] = _iv(np.array(tot), level)
    rows = []
    for name in scen:
        law = laws[name]
        now = float(law.predict(x0)[0])
        row = {"scenario": name, "current_value": now, "natural_value": float(law.predict(x0 + nat)[0])}
        row["natural_gain"] = row["natural_value"] / now - 1.0
        reps_nat = _rep_gain(law, x0, x0 + nat_reps) if n_rep else np.empty(0)
        row["natural_gain_lo"], row["natural_gain_hi"] = _iv(reps_nat, level)
        if h is not None:
            j = scen.index(name)
            # the total hours at the natural mix that hold the same hours of this action
            x_eq = x0 + float(comp[:, j] @ h) / share[name]
            row["curated_value"] = float(law.predict(x_eq)[0])
            row["curated_gain"] = row["curated_value"] / now - 1.0
            xs = np.array(
                [np.nan if hb is None else x0 + float(comp[:, j] @ hb) / share[name] for hb in cur_reps]
            )
            reps_cur = _rep_gain(law, x0, xs) if n_rep else np.empty(0)
            row["curated_gain_lo"], row["curated_gain_hi"] = _iv(reps_cur, level)
        rows.append(row)
    return out, pd.DataFrame(rows)


def _rep_gain(law: Law, x0: float, xs: np.ndarray) -> np.ndarray:
    """Each replicate's relative change of its own law from ``x0`` to ``xs[b]`` (NaN where xs is)."""
    reps = law.replicates[: xs.size]
    est = law.est
    now = est.predict(reps, np.array([x0]))[:, 0]
    safe = np.where(np.isfinite(xs), xs, x0)
    later = np.array([est.predict(t, np.array([x]))[0] for t, x in zip(reps, safe, strict=True)])
    return np.where(np.isfinite(xs), later / now - 1.0, np.nan)


def _hours(v: object) -> str:
    v = float(v)  # type: ignore[arg-type]
    if math.isnan(v):
        return "–"
    return "unbounded" if math.isinf(v) else f"{v:,.0f}" if v >= 10 else f"{v:.3g}"


def _ci(lo: object, hi: object) -> str:
    return "" if math.isnan(float(lo)) else f" [{_hours(lo)}, {_hours(hi)}]"  # type: ignore[arg-type]


def _line(name: str, target: float, row: Mapping[str, object], describe: Mapping[object, str]) -> str:
    nat = f"{_hours(row['natural_hours'])} h{_ci(row['natural_lo'], row['natural_hi'])}"
    text = f"{name} {target:+.1%}: {nat} at the natural mix"
    if "curated_hours" in row:
        k = row["best_cluster"]
        what = describe.get(k, f"{float(row['best_cluster_share']):.0%} {name}")  # type: ignore[arg-type]
        text += (
            f", or {_hours(row['curated_hours'])} h{_ci(row['curated_lo'], row['curated_hi'])} of driving "
            f"like cluster {k} ({what}; the pool holds {float(row['pool_share']):.0%} {name})"  # type: ignore[arg-type]
        )
    return text


def _combined_line(c: Mapping[str, object], describe: Mapping[object, str]) -> str:
    nat = f"{_hours(c['natural_hours'])} h{_ci(c['natural_lo'], c['natural_hi'])}"
    text = f"every target at once: {nat} at the natural mix"
    if "curated_hours" in c:
        if math.isinf(float(c["curated_hours"])):  # type: ignore[arg-type]
            return text + "; no curated plan within the clusters' capacity"
        parts = ", ".join(
            f"{_hours(v)} h like cluster {k}" + (f" ({describe[k]})" if k in describe else "")
            for k, v in sorted(c.get("clusters", {}).items(), key=lambda kv: -kv[1])  # type: ignore[union-attr]
        )
        text += f", or {_hours(c['curated_hours'])} h{_ci(c['curated_lo'], c['curated_hi'])} curated: {parts}"
    return text
