"""The report's open-loop results: FDE, ADE and miss rate per rung against the constant-velocity baseline,
per action type, and every rise of FDE over the ladder judged against its interval and the train runs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.laws.data import SCENARIO_LABELS, SCENARIO_ORDER
from e2e_scale.report.writer import Writer, hours, mean_ci, num, sample_runs
from e2e_scale.stages import registry
from e2e_scale.study import Study


def open_loop_metrics(s: Study, split: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The evaluated runs' metrics and the constant-velocity baseline's, on ``split``."""
    m = s.metrics()
    b = s.baseline()
    return m[m["split"] == split], b[b["split"] == split] if len(b) else b


#: share of a run's last optimiser steps whose mean training loss the rise diagnosis compares [fraction]
TAIL_SHARE = 0.1
#: fewest steps that mean is taken over [steps]
TAIL_MIN_STEPS = 20


def tail_loss(
    losses: Sequence[float], share: float = TAIL_SHARE, min_steps: int = TAIL_MIN_STEPS
) -> tuple[float, float, int]:
    """(mean, standard error, steps) of the training loss over a run's last ``share`` of steps.

    One batch's loss is one draw of a few samples (the demo's last batch of an epoch holds 11): it says
    little about where training ended. The mean over the last tenth of the steps, where the cosine schedule
    has all but stopped moving the weights, does; its standard error from the batches' scatter says how far
    two runs' means must differ to mean anything. NaNs where the log is empty.
    """
    x = np.asarray(losses, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return float("nan"), float("nan"), 0
    n = min(len(x), max(int(min_steps), round(share * len(x))))
    tail = x[-n:]
    se = float(tail.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return float(tail.mean()), se, n


def _training_clause(a: pd.Series, b: pd.Series) -> str | None:
    """What the two rungs' train runs say about a rise beyond noise, or None where they say nothing.

    A larger rung that trained no more steps and ended at a clearly higher training loss is *consistent*
    with under-training, but it passed over each sample fewer times, so it also fits its own (larger)
    training set less closely however well it generalises: only a run with more steps on that rung shows
    whether the test metric follows. The note says which, never more.
    """
    need = ("steps", "tail_loss", "tail_se")
    if not all(k in b and k in a and np.isfinite(a[k]) and np.isfinite(b[k]) for k in need):
        return None
    if b["steps"] > a["steps"]:
        return None
    ep = lambda r: f", {r['epochs']:g} epochs" if "epochs" in r and np.isfinite(r["epochs"]) else ""  # noqa: E731
    n = int(b.get("tail_steps", 0)) or None
    over = f"its last {n} steps" if n else "its last steps"
    figures = (
        f"it trained {b['steps']:.0f} steps{ep(b)} to a mean training loss over {over} of "
        f"{b['tail_loss']:.3f} ± {b['tail_se']:.3f} (the smaller rung {a['steps']:.0f} steps{ep(a)}, "
        f"{a['tail_loss']:.3f} ± {a['tail_se']:.3f})"
    )
    gap = b["tail_loss"] - a["tail_loss"]
    if gap > 2.0 * float(np.hypot(a["tail_se"], b["tail_se"])):
        return (
            f"optimisation is a suspect: {figures}; fewer passes over more data also leave a higher "
            "training loss, so this does not show under-training: more steps on this rung "
            "(`train.min_epochs`, an epoch floor that moves only the rungs below it) tell it"
        )
    return f"not under-training by its training loss: {figures}"


def diagnose_rises(ladder: pd.DataFrame, unit: str = "m") -> list[str]:
    """One line per rung whose metric rises over the previous rung's, and why as far as the study shows.

    ``ladder``: one group's rungs in ascending hours with ``hours``, ``value``, ``lo``, ``hi`` (the value's
    interval; NaN: none), ``seeds``, and the train runs' ``steps``, ``epochs`` and ``tail_loss`` /
    ``tail_se`` / ``tail_steps`` (`tail_loss`; NaN: unknown). A rise that the larger rung's interval covers
    is within the test samples' noise; one beyond it is not, and the training figures say whether
    optimisation is a suspect (`_training_clause`).
    """
    out = []
    rows = ladder.sort_values("hours").reset_index(drop=True)
    for j in range(1, len(rows)):
        a, b = rows.iloc[j - 1], rows.iloc[j]
        if not b["value"] > a["value"]:
            continue
        head = (
            f"{a['hours']:g} h → {b['hours']:g} h: {a['value']:.3f} → {b['value']:.3f} {unit} "
            f"(+{b['value'] - a['value']:.3f})"
        )
        if not np.isfinite(b["lo"]):
            out.append(f"{head}: no interval to judge it by")
            continue
        if b["lo"] <= a["value"]:
            out.append(f"{head}: inside the larger rung's interval [{b['lo']:.3f}, {b['hi']:.3f}]: noise")
            continue
        why = f"{head}: beyond the larger rung's interval [{b['lo']:.3f}, {b['hi']:.3f}], not sample noise"
        clause = _training_clause(a, b)
        if clause:
            why += f"; {clause}"
        if int(b["seeds"]) <= 1:
            why += "; one seed: a seed's luck or the data (run `seeds=[0,1,2]` to tell them apart)"
        else:
            why += f"; {int(b['seeds'])} seeds agree: not a seed's luck"
        out.append(why)
    return out


_NO_TRAIN = (np.nan, np.nan, np.nan, np.nan, 0)


def _runs_mean(runs: list[tuple]):
    """k -> the runs' mean of their k-th training figure (NaN where there is none)."""
    return lambda k: float(np.nanmean([x[k] for x in runs])) if runs else np.nan


def _rung_ci(
    rungs: pd.DataFrame, group: str, metric: str, scenario: str, h: float
) -> tuple[float, float] | None:
    """fit-laws' interval of one rung's value (its rungs table), None where it has none."""
    if rungs.empty:
        return None
    t = rungs[
        (rungs["group"] == group)
        & (rungs["metric"] == metric)
        & (rungs["scenario"] == scenario)
        & np.isclose(rungs["rung_hours"], h)
    ]
    return (float(t["lo"].iloc[0]), float(t["hi"].iloc[0])) if len(t) else None


def _rises_section(w: Writer, s: Study, allm: pd.DataFrame, rung_iv: pd.DataFrame) -> None:
    """Every rise of FDE over the ladder, judged against its interval and the train runs' own figures."""
    fde = allm[allm["metric"] == "fde"]
    train = {}  # evaluate run name -> its train run's (steps, epochs, tail mean, its s.e., tail steps)
    for r in s.evaluated():
        if not r.train.complete:
            continue
        reader = registry.reader_of(r.train)
        summ = reader.summary
        try:
            tail = tail_loss(reader.steps()["loss"])
        except (OSError, KeyError, ValueError):  # a run without its step log: no training figures
            tail = (np.nan, np.nan, 0)
        train[r.evaluate.name] = (
            float(summ.get("total_steps", np.nan)),
            float(summ.get("epochs", np.nan)),
            *tail,
        )
    lines = []
    for (b, c), g in fde.groupby(["backbone", "cameras"]):
        rows = []
        for h, gh in g.groupby("hours"):
            if len(gh) == 1 and {"lo", "hi"} <= set(gh.columns):  # one run: its own interval, as the table
                iv: tuple[float, float] | None = (float(gh["lo"].iloc[0]), float(gh["hi"].iloc[0]))
            else:
                iv = _rung_ci(rung_iv, f"{b}-{int(c)}cam", "fde", "all", h)
            runs = [train.get(name, _NO_TRAIN) for name in gh.get("run", pd.Series(dtype=str))]
            mean = _runs_mean(runs)
            rows.append(
                {
                    "hours": float(h),
                    "value": float(gh["value"].mean()),
                    "lo": iv[0] if iv else np.nan,
                    "hi": iv[1] if iv else np.nan,
                    "seeds": gh["seed"].nunique(),
                    "steps": mean(0),
                    "epochs": mean(1),
                    "tail_loss": mean(2),
                    # the seeds' mean: its s.e. is the root of the mean variance over the seeds
                    "tail_se": float(np.sqrt(np.nanmean([x[3] ** 2 for x in runs]) / len(runs)))
                    if runs
                    else np.nan,
                    "tail_steps": int(min(x[4] for x in runs)) if runs else 0,
                }
            )
        lines += [f"{b}-{int(c)}cam, {x}" for x in diagnose_rises(pd.DataFrame(rows))]
    if lines:
        w.doc.p(
            "**FDE rises over the ladder** (judged against the larger rung's interval; the training figures "
            "are each train run's total steps and its mean training loss over its last "
            f"{TAIL_SHARE:.0%} of steps ± its standard error):"
        )
        w.doc.bullets(lines)
    else:
        w.doc.p("FDE falls at every rise of the ladder.")


def open_loop_section(w: Writer, s: Study, split: str, n_sample_runs: int) -> None:
    d = w.doc
    d.h(2, "3. Open-loop results per rung")
    metrics, base = open_loop_metrics(s, split)
    d.h(3, "FDE per rung vs constant-velocity baseline")
    if metrics.empty:
        d.p("No evaluated run yet.")
        return
    level = float(s.cfg.evaluate.interval.level)
    rung_iv = s.fit_tables().get("rungs", pd.DataFrame())
    if len(rung_iv) and str(s.cfg.fit_laws.split) != split:
        rung_iv = pd.DataFrame()
    d.p(
        f"Each value with its {level:.0%} bootstrap interval over the {split} samples (evaluate resamples "
        f"blocks of {float(s.cfg.evaluate.interval.block_s):g} s of one session: nearby frames are not "
        "independent evidence); where a rung has several seeds, the mean over seeds with fit-laws' interval "
        "over seeds and samples and the seeds' standard deviation. `achieved (h)` is what the rung holds, "
        "the hours the laws are fitted at. The constant-velocity baseline "
        "drives straight ahead at the current speed on the same samples; every rung should beat it, or the "
        "curve measures an unfinished optimisation rather than data."
        + (
            ""
            if len(base)
            else " **The baseline is absent** from these evaluate artifacts (built before it)."
        )
    )
    rows = []
    allm = metrics[metrics["scenario"] == "all"]
    for (h, b, c), g in allm.groupby(["hours", "backbone", "cameras"]):
        row: dict[str, Any] = {
            "rung (h)": hours(h),
            "achieved (h)": num(g["achieved_hours"].mean(), 4) if "achieved_hours" in g else "–",
            "backbone": b,
            "cameras": int(c),
            "seeds": g["seed"].nunique(),
        }
        for metric, label in (("fde", "FDE [m]"), ("ade", "ADE [m]"), ("mr", "MR@2m")):
            iv = _rung_ci(rung_iv, f"{b}-{int(c)}cam", metric, "all", h)
            row[label] = mean_ci(g[g["metric"] == metric], iv)
        if len(base):
            gb = base[(base["scenario"] == "all") & (base["hours"] == h) & (base["backbone"] == b)]
            gb = gb[gb["cameras"] == c]
            cv = gb.loc[gb["metric"] == "fde", "value"].mean()
            fde = g.loc[g["metric"] == "fde", "value"].mean()
            row["CV FDE [m]"] = num(cv)
            row["CV ADE [m]"] = num(gb.loc[gb["metric"] == "ade", "value"].mean())
            row["CV MR@2m"] = num(gb.loc[gb["metric"] == "mr", "value"].mean())
            row["FDE / CV"] = num(fde / cv) if cv and not np.isnan(cv) else "–"
            row["beats CV"] = "✓" if fde < cv else "✗"
        else:
            row["CV FDE [m]"] = "n/a"
        rows.append(row)
    d.table(pd.DataFrame(rows))
    _rises_section(w, s, allm, rung_iv)
    d.h(3, "FDE per action type")
    fde = metrics[(metrics["metric"] == "fde") & metrics["scenario"].isin(SCENARIO_ORDER)]
    present = [x for x in SCENARIO_ORDER if x in set(fde["scenario"])]
    by_rung = []
    for (h, b, c), g in fde.groupby(["hours", "backbone", "cameras"]):
        row = {"rung (h)": hours(h), "backbone": b, "cameras": int(c)}
        for sc in present:
            iv = _rung_ci(rung_iv, f"{b}-{int(c)}cam", "fde", sc, h)
            row[f"{SCENARIO_LABELS.get(sc, sc)} FDE [m]"] = mean_ci(g[g["scenario"] == sc], iv)
        by_rung.append(row)
    d.table(pd.DataFrame(by_rung))
    for r in sample_runs(s.evaluated(), n_sample_runs):
        w.copy_figure(
            r.evaluate,
            "trajectories.png",
            f"Predicted (x) against true (o) 3 s paths on {r.label}, last evaluated split",
            prefix=f"evaluate-{r.evaluate.name}",
        )
