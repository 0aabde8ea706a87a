"""The report's results: open-loop FDE per rung against the constant-velocity baseline, the scaling curves
(Figure 1), closed-loop MDBF against hours and the hardware and wall time of every stage."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale import __version__, study_figures
from e2e_scale.laws.data import METRIC_LABELS, SCENARIO_LABELS, SCENARIO_ORDER
from e2e_scale.report.closed_loop_curve import curve_section
from e2e_scale.report.fit import skipped
from e2e_scale.report.writer import Writer, hours, mdbf_text, mean_ci, num, sample_runs
from e2e_scale.stages import registry
from e2e_scale.store import git_revision, host_record
from e2e_scale.study import Study, fitted_law


def _open_loop(s: Study, split: str) -> tuple[pd.DataFrame, pd.DataFrame]:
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
    metrics, base = _open_loop(s, split)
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


def _laws(table2: pd.DataFrame) -> dict[tuple[str, str], tuple[str, Any]]:
    out = {}
    for _, row in table2.iterrows():
        out[(str(row["group"]), str(row["scenario"]))] = (
            str(row["estimator"]),
            lambda x, row=row: fitted_law(row, x),
        )
    return out


def scaling_section(w: Writer, s: Study, split: str) -> None:
    d = w.doc
    d.h(2, "4. Scaling curves per action type and backbone (Figure 1)")
    table2 = s.fit_tables().get("table2", pd.DataFrame())
    points = s.fit_points()
    metric = str(s.cfg.fit_laws.metric).lower()
    if not points.empty and "metric" in points:
        points = points[points["metric"] == metric]
    if "split" in points:
        points = points[points["split"] == split]
    laws = _laws(table2) if not table2.empty else {}
    unit = METRIC_LABELS.get(metric, metric.upper()) + (" [m]" if metric in ("fde", "ade") else "")
    rung_table = s.fit_tables().get("rungs", pd.DataFrame())
    path = study_figures.scaling_by_action(
        points, laws, w.fig_path("study-scaling_by_action.png"), unit, w.dpi, rung_table
    )
    level = float(s.cfg.fit_laws.bootstrap.level)
    w.own_figure(
        path,
        f"{unit} against training hours per action type and backbone, with the law fit-laws chose for each "
        f"(Table 2), extended ×4 beyond the largest rung; error bars: each rung's {level:.0%} interval "
        "(test samples and seeds resampled), points at the hours each rung holds",
    )
    if path is None:
        d.p("No fitted points.")
    fit = s.fit_laws
    done = fit is not None and fit.complete
    figs = [f for f in registry.reader_of(fit).figures() if f.name.startswith("model_size_")] if done else []
    for p in figs:
        w.copy_figure(
            fit, f"figures/{p.name}", f"Figure 1 (fit-laws): both backbones per action type, {p.stem}"
        )
    if not figs:
        why = "; ".join(t.removeprefix("**skipped** ") for t in skipped(s, "model_size"))
        d.p(f"No two-backbone figure: fit-laws skipped the model-size comparison ({why or 'one backbone'}).")


def closed_loop_section(w: Writer, s: Study, split: str, n_sample_runs: int) -> None:
    d = w.doc
    d.h(2, "6. Closed loop: MDBF against training hours")
    driven = s.driven()
    keyed = [r for r in s.runs if r.closed_loop is not None]
    todo = [r for r in keyed if not r.closed_loop.complete]
    if not driven:
        if todo:
            d.p(
                f"Closed-loop not run (0 of {len(keyed)} runs driven): build one with "
                f"`{todo[0].closed_loop.build_command}`, or every run with `{w.commands.pipeline}`."
            )
        else:
            d.p(f"Closed-loop not available for this config: {'; '.join(s.notes) or 'no run in the grid'}.")
        return
    mdbf = s.mdbf()
    c = s.cfg.closed_loop
    scenarios = c.sim.scenarios if "scenarios" in c.sim else c.scenarios  # a backend's own roads
    d.p(
        f"{len(driven)} of {len(keyed)} runs driven in `closed_loop/sim={c.sim.name}` "
        f"({', '.join(scenarios)}; "
        f"{c.instances} instance(s) of {c.length_km} km each at {c.rate_hz} Hz). A failure is the footprint "
        f"leaving the drivable area; MDBF = distance / failures with the {float(c.confidence):.0%} Poisson "
        "(Garwood) interval; a run without failure has only a lower bound."
    )
    table = pd.DataFrame(
        {
            "rung (h)": mdbf["hours"].map(hours),
            "backbone": mdbf["backbone"],
            "cameras": mdbf["cameras"],
            "seed": mdbf["seed"],
            "scenario": mdbf["scenario"],
            "distance [km]": mdbf["distance_km"].map(num),
            "failures": mdbf["failures"],
            "MDBF [km]": [mdbf_text(r) for _, r in mdbf.iterrows()],
            "oracle failures": mdbf["oracle_failures"],
        }
    )
    d.table(table)
    curve_section(w, mdbf)
    if todo:
        d.p(f"{len(todo)} run(s) not driven yet; the first: `{todo[0].closed_loop.build_command}`.")
    metrics, base = _open_loop(s, split)
    fde = metrics[(metrics["metric"] == "fde") & (metrics["scenario"] == "all")]
    cv = base[(base["metric"] == "fde") & (base["scenario"] == "all")] if len(base) else None
    path = study_figures.closed_vs_open_loop(
        fde, mdbf[mdbf["scenario"] == "all"], w.fig_path("study-closed_vs_open_loop.png"), cv, w.dpi
    )
    w.own_figure(
        path,
        f"Closed-loop MDBF (all scenarios, Poisson interval; ▵ no failure: lower bound) beside open-loop FDE "
        f"({split} split) against training hours",
    )
    for r in sample_runs(driven, n_sample_runs):
        prefix = f"closed-loop-{r.closed_loop.name}"
        w.copy_figure(r.closed_loop, "failures.png", f"Failures of {r.label}: where it left the road", prefix)
        w.copy_figure(
            r.closed_loop, "rollout.gif", f"Rollout of {r.label}: front camera and predicted path", prefix
        )


def hardware_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "7. Hardware and wall time")
    man = s.manifests()
    me = host_record()
    d.p(
        f"This report: built {datetime.now(UTC).isoformat(timespec='seconds')} on `{me['hostname']}` "
        f"({me['cpu']}, {me['cores']} cores, GPU: {me['gpu'] or 'none'}) by e2e-scale {__version__}, git "
        f"{(git_revision() or 'unknown')[:12]}. Wall time is each artifact's `build_seconds` (its manifest), "
        "summed over the grid for train, evaluate and closed-loop; the machine is the one that built it."
    )
    if man.empty:
        return
    man = man.assign(
        machine=[
            f"{h} ({cpu}, {int(c)} cores, GPU: {g or 'none'})" if h else "unknown (built before host records)"
            for h, cpu, c, g in zip(
                man["hostname"], man["cpu"], man["cores"].fillna(0), man["gpu"], strict=True
            )
        ]
    )
    rows = []
    built = set(man["stage"])
    for stage in [st for st in registry.stages() if st in built]:  # the registry's order: data stages first
        g = man[man["stage"] == stage]
        rows.append(
            {
                "stage": stage,
                "artifacts": len(g),
                "wall time [s]": num(g["build_seconds"].sum(), 1),
                "per artifact [s]": num(g["build_seconds"].mean(), 1),
                "built on": "; ".join(sorted(set(g["machine"]))),
            }
        )
    rows.append(
        {
            "stage": "**total**",
            "artifacts": len(man),
            "wall time [s]": num(man["build_seconds"].sum(), 1),
            "per artifact [s]": "",
            "built on": "",
        }
    )
    d.table(pd.DataFrame(rows))
    speed_choices(w, s)
    sizing_note(w, s)


def sizing_note(w: Writer, s: Study) -> None:
    """What ``pipeline.budget_s`` predicted on this machine and shrank (``<paths.root>/.sizing/``)."""
    import json
    from pathlib import Path

    path = Path(str(s.cfg.paths.root)) / ".sizing" / "pipeline.json"
    if not path.is_file():
        return
    doc = json.loads(path.read_text())
    shrunk = "; ".join(doc.get("steps") or []) or "nothing (the prediction is within the budget)"
    probes = ", ".join(
        f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in doc.get("probe", {}).items()
    )
    w.doc.p(
        f"Sized to a budget: `pipeline.budget_s={doc['budget_s']:g}` predicted "
        f"{sum(doc['predicted_s'].values()):.0f} s on {doc.get('cpu_model', '?')} from its probes "
        f"({probes}) "
        f"and shrank the study: {shrunk} "
        f"(predicted after: {doc['after_s']:.0f} s{'' if doc.get('holds', True) else ', still over'})."
    )


def speed_choices(w: Writer, s: Study) -> None:
    """What ``train.precision=auto`` chose for each run on the machine that trained it, and why; where
    its frames came from (the frame cache's budget, JPEGs decoded on cpu or gpu)."""
    rows, frame_rows = [], []
    for r in s.runs:
        train = r.artifacts.get("train")
        if train is None or not train.complete:
            continue
        summary = registry.reader_of(train).summary
        if fr := summary.get("frames"):
            frame_rows.append(
                {
                    "run": r.label,
                    "frames": fr.get("source"),
                    "why": fr.get("reason"),
                    "cache [GB]": fr.get("cache_gb"),
                    "budget [GB]": fr.get("budget_gb"),
                    "free disk [GB]": fr.get("free_disk_gb"),
                    "RAM [GB]": fr.get("ram_gb"),
                }
            )
        probe = summary.get("precision_probe") or {}
        if not probe:
            continue
        machine = probe.get("machine") or {}
        rows.append(
            {
                "run": r.label,
                "requested": probe.get("requested"),
                "used": probe.get("resolved"),
                "layout": summary.get("memory_format", "contiguous"),
                "why": probe.get("reason"),
                "CPU": f"{machine.get('cpu_model', '?')}, {machine.get('cpu_capability', '?')}, "
                f"AMX {'yes' if machine.get('amx') else 'no'}, {machine.get('threads', '?')} thread(s)"
                + (f", oneDNN capped at {isa}" if (isa := machine.get("onednn_max_isa")) else ""),
            }
        )
    if rows:
        w.doc.p(
            "Speed choices: `train.precision=auto` times the run's own training step in fp32 and bf16 on the "
            "machine that trains it and keeps bf16 only where it is clearly faster; the resolved value is "
            "part of the run's key. `train.memory_format=auto` takes the encoder's layout (contiguous or "
            "channels-last) from the same probe; it changes speed, not the model, and is not in the key."
        )
        w.doc.table(pd.DataFrame(rows))
    if frame_rows:
        w.doc.p(
            "Frames: the decoded frame cache where it fits `train.frame_cache_budget_gb` (auto: half the "
            "free disk at the artifact root and half the RAM, so the page cache holds it), else JPEGs "
            "decoded on the fly (`train.decode`: cv2 in the workers, or batched on the GPU)."
        )
        w.doc.table(pd.DataFrame(frame_rows))
