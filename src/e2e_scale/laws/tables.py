"""Tables as CSV and Markdown: a tiny Markdown writer (no ``tabulate``) and the paper's cell formats.

CSV keeps every number (infinite hours are written ``unreachable``, never as a number); Markdown shows
``value [lo, hi]`` cells with hours as whole numbers with thousands separators, as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from e2e_scale.laws.data import METRIC_LABELS, SCENARIO_LABELS
from e2e_scale.markdown import markdown_table


def fmt_hours(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if not math.isfinite(v):
        return "unreachable" if v > 0 else "–"
    return f"{v:,.0f}"


def fmt_num(v: float, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if not math.isfinite(v):
        return "∞" if v > 0 else "−∞"
    return f"{v:.{digits}g}"


def with_ci(v: float, lo: float, hi: float, fmt=fmt_num, unbounded: str = "unbounded") -> str:
    """``v [lo, hi]``; an infinite upper end reads as 'unbounded'; no interval: just ``v``."""
    cell = fmt(v)
    if lo is None or hi is None or (isinstance(lo, float) and math.isnan(lo)):
        return cell
    if not math.isfinite(lo) and lo > 0:  # even the interval's lower end never reaches the target
        return f"{cell} (every interval replicate: unreachable)"
    hi_s = unbounded if not math.isfinite(hi) and hi > 0 else fmt(hi)
    lo_s = "−" + unbounded if not math.isfinite(lo) and lo < 0 else fmt(lo)
    return f"{cell} [{lo_s}, {hi_s}]"


def markdown(df: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table of ``df``'s cells as strings."""
    return markdown_table(df)


def csv_ready(df: pd.DataFrame) -> pd.DataFrame:
    """Infinite hours become 'unreachable' so no CSV reader mistakes them for a number."""
    out = df.copy()
    for col in out.columns:
        if pd.api.types.is_float_dtype(out[col]) and np.isinf(out[col]).any():
            out[col] = out[col].astype(object).where(~np.isinf(out[col].astype(float)), "unreachable")
    return out


def scenario_label(sc: str) -> str:
    return SCENARIO_LABELS.get(sc, sc)


def _params_cells(row: pd.Series, names: Sequence[str]) -> dict[str, str]:
    out = {}
    for k in names:
        if k in row and not (isinstance(row[k], float) and math.isnan(row[k])):
            out[k] = with_ci(row[k], row.get(f"{k}_lo", np.nan), row.get(f"{k}_hi", np.nan))
        else:
            out[k] = "–"
    return out


def _action_with_estimator(df: pd.DataFrame) -> list[str]:
    """``Lane change [M2]``: the action type with the estimator fitted to it, as the paper labels rows."""
    return [f"{scenario_label(s)} [{e}]" for s, e in zip(df["scenario"], df["estimator"], strict=True)]


def _ci_cells(df: pd.DataFrame, value: str, lo: str, hi: str, fmt=fmt_num) -> list[str]:
    """``value [lo, hi]`` cells of three columns."""
    return [with_ci(v, a, b, fmt) for v, a, b in zip(df[value], df[lo], df[hi], strict=True)]


def pretty(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """The Markdown view of one analysis table, close to the paper's layout."""
    if df.empty:
        return df
    if name == "rungs":
        return pd.DataFrame(
            {
                "group": df["group"],
                "metric": df["metric"].map(lambda m: METRIC_LABELS.get(m, m)),
                "action type": df["scenario"].map(scenario_label),
                "rung (h)": df["rung_hours"].map(lambda v: f"{v:g}"),
                "achieved (h)": df["achieved_hours"].map(lambda v: f"{v:.4g}"),
                "value [interval]": _ci_cells(df, "value", "lo", "hi"),
                "seeds": df["seeds"],
                "rise beyond interval": df["rise_outside_interval"].map(lambda v: "⚠" if v else ""),
                "change from previous [paired interval]": _ci_cells(df, "change", "change_lo", "change_hi"),
                "interval": df["interval"],
            }
        )
    if name == "selection":
        weight = {"weight": df["weight"].map(lambda v: fmt_num(v, 3))} if "weight" in df.columns else {}
        return pd.DataFrame(
            {
                "group": df["group"],
                "action type": df["scenario"].map(scenario_label),
                "estimator": df["estimator"],
                "params": df["n_params"],
                "MSE val": df["mse_val"].map(lambda v: fmt_num(v, 4)),
                "RMSLE val": df["rmsle_val"].map(fmt_num),
                "RMSLE fit": df["rmsle_fit"].map(fmt_num),
                "chosen": df["chosen"].map(lambda v: "✓" if v else ""),
                **weight,
                "status": df["status"],
            }
        )
    if name == "table1":
        return pd.DataFrame(
            {
                "group": df["group"],
                "action type": _action_with_estimator(df),
                "target FDE": df["target"].map(lambda v: f"{v:.3f}"),
                "actual (h)": df["actual_hours"].map(fmt_hours),
                "pred. (h)": _ci_cells(df, "pred_hours", "pred_lo", "pred_hi", fmt_hours),
                "": df["direction"],
            }
        )
    if name in ("table2", "table3", "points", "comparison"):
        names = [k for k in ("beta", "c", "eps_inf", "gamma", "eps_0", "alpha") if k in df.columns]
        names += [k for k in df.columns if k.startswith("w_") and not k.endswith(("_lo", "_hi"))]
        rows = []
        for _, r in df.iterrows():
            base = {"group": r["group"]}
            if name == "table3":
                base["metric"] = METRIC_LABELS.get(r["metric"], r["metric"])
            else:
                base["action type"] = scenario_label(r["scenario"])
            if name == "points":
                base["# points"] = int(r["n_points"])
                base["scored on (h)"] = r["test_hours"]
            base["estimator"] = r["estimator"]
            base.update(_params_cells(r, names))
            if name == "points":
                sd = r["rmse_sd"]
                base["extrapolation RMSE"] = f"{r['extrapolation_rmse']:.4f}" + (
                    "" if math.isnan(sd) else f" ± {sd:.4f}"
                )
                base["RMSE CI"] = with_ci(r["extrapolation_rmse"], r["rmse_lo"], r["rmse_hi"]).split(" ", 1)[
                    -1
                ]
            elif name == "comparison":
                base["RMSLE"] = fmt_num(r.get("rmsle", np.nan))
                base["status"] = r.get("status", "")
            else:
                base["RMSLE"] = fmt_num(r["rmsle"])
            rows.append(base)
        return pd.DataFrame(rows)
    if name == "extrapolation":
        return pd.DataFrame(
            {
                "group": df["group"],
                "action type": _action_with_estimator(df),
                "improvement": df["improvement_pct"].map(lambda v: f"{v:g} %"),
                "target FDE": df["target_fde"].map(lambda v: f"{v:.4f}"),
                "extra hours over the largest rung": _ci_cells(df, "extra_hours", "lo", "hi", fmt_hours),
                "from (h)": df["largest_hours"].map(fmt_hours),
            }
        )
    if name == "model_size":
        return pd.DataFrame(
            {
                "comparison": df["group"],
                "action type": df["scenario"].map(scenario_label),
                "target FDE": df["target_fde"].map(lambda v: f"{v:.3f}"),
                "baseline (h)": df["baseline_hours"].map(fmt_hours),
                "larger needs (h)": _ci_cells(df, "larger_hours", "larger_lo", "larger_hi", fmt_hours),
                "reduction": _ci_cells(
                    df, "reduction_pct", "reduction_lo", "reduction_hi", lambda x: f"{x:.0f} %"
                ),
                "note": df["note"],
            }
        )
    if name == "cameras":
        fde_cols = [c for c in df.columns if c.startswith("fde_")]
        out = pd.DataFrame(
            {
                "backbone": df["backbone"],
                "action type": df["scenario"].map(scenario_label),
                "rung (h)": df["rung_hours"].map(fmt_hours),
            }
        )
        for c in fde_cols:
            out[c.replace("fde_", "FDE ")] = df[c].map(lambda v: f"{v:.3f}")
        out["improvement"] = _ci_cells(df, "improvement_pct", "lo", "hi", lambda x: f"{x:.1f} %")
        out["seeds"] = df["seeds"]
        return out
    return df


def write(name: str, df: pd.DataFrame, folder: Path) -> str:
    """``<name>.csv`` and ``<name>.md`` in ``folder``; returns the Markdown for the report."""
    folder.mkdir(parents=True, exist_ok=True)
    csv_ready(df).to_csv(folder / f"{name}.csv", index=False)
    md = markdown(pretty(name, df))
    (folder / f"{name}.md").write_text(md)
    return md
