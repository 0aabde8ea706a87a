"""The data-collection plan's inputs and outputs: laws with replicates from fit-laws' points, the figure,
the Markdown. Pure functions of DataFrames (the figure writes the one PNG it is given a path for)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.errors import UserError
from e2e_scale.laws.plan import SCENARIO_ACTIONS, Law, PlanResult, greedy_hours, laws_from_table
from e2e_scale.laws.settings import ProtocolSettings
from e2e_scale.markdown import markdown_table

#: what the plan says of its own model until the held-out experiment has measured it
UNTESTED = (
    "The curated plan assumes that an action type's error follows that action's own hours, not the total. "
    "That assumption is untested on this study (pipeline.plan_check runs the held-out experiment: "
    "a curated rung against a natural-mix rung of equal hours); until it is measured, the natural-mix "
    "hours are the plan to rely on."
)


def laws_with_replicates(
    table2: pd.DataFrame,
    points: pd.DataFrame,
    replicates: pd.DataFrame,
    settings: ProtocolSettings,
    group: str | None,
) -> tuple[str, dict[str, Law]]:
    """The chosen law of each action type of ``group`` (fit-laws' Table 2) with its bootstrap replicates,
    refitted exactly as fit-laws fits Table 2 (same curves, same bootstrap stream: the same replicates)."""
    from dataclasses import replace

    from e2e_scale.laws.analyses.runner import Runner
    from e2e_scale.laws.analyses.table2 import all_rungs
    from e2e_scale.laws.data import attach_draws, build_curves, split_group, validate_points

    name, laws = laws_from_table(table2, group)
    if points.empty or settings.bootstrap.replicates <= 0:
        return name, laws
    curves, _ = build_curves(validate_points(points), [])
    if not replicates.empty:
        curves = attach_draws(curves, replicates)
    backbone, cameras = split_group(name)
    runner = Runner(curves, settings, progress=False)
    out = {}
    for sc, law in laws.items():
        c = runner.curves.get((settings.metric, sc, backbone, cameras))
        found = None if c is None else all_rungs(runner, name, c, law.estimator, [], {"scenarios": []})
        bf = None if found is None else found[1]
        reps = bf.good if bf is not None and bf.n_ok else law.replicates
        out[sc] = replace(law, replicates=np.asarray(reps, float))
    return name, out


def current_hours(points: pd.DataFrame, group: str) -> float:
    """The largest rung fitted (the hours a rung really holds where the table says): the hours now [h]."""
    from e2e_scale.laws.data import split_group

    if points.empty:
        raise UserError("plan_data.current_hours: the laws carry no fitted points; give the hours you hold")
    backbone, cameras = split_group(group)
    df = points
    if {"backbone", "cameras"} <= set(df.columns):
        mine = df[(df["backbone"].astype(str) == backbone) & (df["cameras"].astype(int) == cameras)]
        df = mine if len(mine) else df
    col = (
        "achieved_hours" if "achieved_hours" in df.columns and df["achieved_hours"].notna().any() else "hours"
    )
    return float(df[col].max())


def describe_clusters(clusters: pd.DataFrame, mix: pd.DataFrame) -> dict[object, str]:
    """A few words per cluster: its largest action shares and its dominant road type (split's ODD columns)."""
    scen = [c for c in mix.columns if c in SCENARIO_ACTIONS]
    road = [c for c in clusters.columns if str(c).startswith("road_type:")]
    odd = clusters.set_index("cluster")[road] if road and "cluster" in clusters.columns else None
    out = {}
    for k, (_, row) in zip(mix["cluster"].tolist(), mix.iterrows(), strict=True):  # the clusters' own type
        shares = ", ".join(f"{row[s] / row['hours']:.0%} {s}" for s in scen if row["hours"] > 0)
        words = shares
        if odd is not None and k in odd.index and odd.loc[k].notna().any():
            words += f"; mostly {str(odd.loc[k].astype(float).idxmax()).split(':', 1)[1]}"
        out[k] = words
    return out


def plan_figure(
    laws: Mapping[str, Law],
    result: PlanResult,
    mix: pd.DataFrame | None,
    x0: float,
    capacity: float | None,
    path: Path,
    dpi: int = 110,
) -> Path | None:
    """Extra hours against the error reduction aimed at, per targeted action type: the natural mix (solid)
    and the curated plan (dashed), each target marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    planned = result.targets[result.targets["status"] == "planned"] if len(result.targets) else result.targets
    if planned.empty:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, row in enumerate(planned.itertuples()):
        law = laws[row.scenario]
        best = law.floor() / float(law.predict(x0)[0]) - 1.0
        ts = -np.linspace(1e-4, min(-best * 0.98, max(-2 * row.target, 0.02)), 60)
        xs = np.array([law.required_hours(float(t), x0)[0] for t in ts]) - x0
        color = f"C{i}"
        ax.plot(-100 * ts, xs, color=color, label=f"{row.scenario}: natural mix")
        ax.plot(-100 * row.target, row.natural_hours, "o", color=color)
        if mix is not None and "curated_hours" in planned.columns and not math.isnan(row.curated_hours):
            share = float(mix[row.scenario].sum() / mix["hours"].sum())
            comp = mix[row.scenario].to_numpy(float) / mix["hours"].to_numpy(float)
            cap = np.full(len(mix), np.inf) if capacity is None else capacity * mix["hours"].to_numpy(float)
            ax.plot(
                -100 * ts,
                greedy_hours(share * xs, comp, cap),
                "--",
                color=color,
                label=f"{row.scenario}: curated",
            )
            ax.plot(-100 * row.target, row.curated_hours, "s", color=color)
    ax.set_xlabel("error reduction aimed at [%]")
    ax.set_ylabel(f"extra hours beyond {x0:,.4g} h [h]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Hours to a target: natural mix against curated collection")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _pct_ci(v: float, lo: float, hi: float) -> str:
    if v is None or math.isnan(v):
        return "–"
    ci = "" if lo is None or math.isnan(lo) else f" [{lo:+.1%}, {hi:+.1%}]"
    return f"{v:+.1%}{ci}"


def plan_markdown(
    result: PlanResult,
    group: str,
    x0: float,
    n_replicates: int,
    level: float,
    curated: bool,
    assumption: str = UNTESTED,
) -> str:
    """plan.md: a plain-language line per target, the combined plan, the expected gains, the assumption."""
    lines = [
        f"# Data-collection plan ({group})",
        "",
        f"Extra hours beyond the {x0:,.4g} h the laws were fitted up to, for each target on its own"
        + (
            f"; intervals: {level:.0%} percentile over {n_replicates} bootstrap replicates of the laws."
            if n_replicates
            else "; no bootstrap replicates: no intervals."
        ),
        "",
        *[f"- {line}" for line in result.lines],
        "",
    ]
    if not curated:
        lines += ["No cluster composition was given: only the natural-mix plan is made.", ""]
    g = result.gains
    if not g.empty:
        view = pd.DataFrame(
            {
                "action type": g["scenario"],
                "now": g["current_value"].map(lambda v: f"{v:.4g}"),
                "natural mix": [
                    _pct_ci(v, a, b)
                    for v, a, b in zip(
                        g["natural_gain"], g["natural_gain_lo"], g["natural_gain_hi"], strict=True
                    )
                ],
            }
        )
        if "curated_gain" in g.columns:
            view["curated"] = [
                _pct_ci(v, a, b)
                for v, a, b in zip(g["curated_gain"], g["curated_gain_lo"], g["curated_gain_hi"], strict=True)
            ]
        lines += [
            "## Expected change of every action type's error, all targets at once",
            "",
            markdown_table(view),
            "",
        ]
    lines += ["## What the plan assumes", "", assumption, ""]
    return "\n".join(lines)
