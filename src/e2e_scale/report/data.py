"""The report's opening: title, the protocol table, dataset and ODD (Figure 2, splits, labels, ladder) and the
training schedules (Figure 3), from the data stages' and plan's artifacts."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd

from e2e_scale import protocol
from e2e_scale.report.writer import Writer, hours, num, pct, summary
from e2e_scale.stages import registry
from e2e_scale.study import Study, profile_name

#: the generate artifact's figures the report shows: (file, caption)
GENERATE_FIGURES = (
    (
        "contact_sheet.png",
        "Figure 2: sample front-camera frames with the ground-truth 3 s trajectory overlaid",
    ),
    ("regions.png", "Regions of the synthetic world: lanes and driven sessions"),
)
#: the split artifact's figures the report shows: (file, caption)
SPLIT_FIGURES = (
    ("odd_report.png", "ODD mix per split (black: the target)"),
    ("map.png", "Sessions coloured by split"),
    ("cluster_sizes.png", "Session-cluster sizes"),
)
#: the label artifact's figures the report shows: (file, caption)
LABEL_FIGURES = (
    ("speed_distribution.png", "Speed distribution of the ego vehicle (appendix)"),
    ("action_distance_distribution.png", "Distribution of the action distance (appendix)"),
    ("turn_alignment.png", "Turn angle alignment: local tangents against lanelet chords"),
)


def header(w: Writer, s: Study) -> None:
    """Title, what the study is (profile, data, grid) and how to rebuild it."""
    d = w.doc
    cfg = s.cfg
    profile = profile_name(cfg, s.overrides)
    d.h(1, f"Data scaling laws for end-to-end driving: study report ({profile})")
    if s.source:
        source = f"your logs, `source={s.source}`"
    else:
        source = f"the synthetic world (`generate` artifact `{s.data['generate'].path}`)"
    backbones = sorted({r.backbone for r in s.runs})
    cameras = sorted({r.cameras for r in s.runs})
    seeds = sorted({r.seed for r in s.runs})
    rungs = sorted({(r.hours, r.rung) for r in s.runs})
    d.p(
        f"Profile **{profile}** (run name `{cfg.run_name}`); data: {source}. Ladder {rungs[0][1]} … "
        f"{rungs[-1][1]} ({len(rungs)} rungs); grid: backbones {backbones} × cameras {cameras} × seeds "
        f"{seeds} = {len(s.runs)} runs, {len(s.evaluated())} evaluated, {len(s.driven())} driven "
        f"closed-loop. Open-loop numbers are on the **{cfg.fit_laws.split}** split (geographically "
        "disjoint from training)."
        if rungs
        else f"Profile **{profile}**; data: {source}; the grid is empty."
    )
    missing = [r for r in s.runs if not r.evaluate.complete]
    if missing:
        d.p(
            f"**{len(missing)} of {len(s.runs)} runs are not evaluated** and are missing from every table; "
            f"build the first with `{missing[0].evaluate.build_command}` (or the whole study with "
            f"`{w.commands.pipeline}`)."
        )
    d.p(f"Rebuild this report with `{w.commands.report}`.")


def training_devices(s: Study) -> list[str]:
    """'GPU' or 'CPU' for every finished train artifact: the machine it was built on and its train.device."""
    man = s.manifests()
    train = man[man["stage"] == "train"]
    if str(s.cfg.train.device) == "cpu":
        return ["CPU"] * len(train)
    return ["GPU" if gpu else "CPU" for gpu in train["gpu"]]


def protocol_section(w: Writer, s: Study, devices: Iterable[str] = ()) -> None:
    """Every setting where this config departs from the paper's protocol (``e2e_scale.protocol.PAPER``)."""
    d = w.doc
    d.h(2, "Protocol")
    table = protocol.differences(s.cfg, trained_on=devices)
    if table.empty:
        d.p(
            f"This study follows the paper's protocol in all {len(protocol.PAPER)} settings "
            "`e2e_scale.protocol.PAPER` compares (each with the paper's section)."
        )
        return
    d.p(
        "Where this study departs from the paper's protocol, computed from this config against "
        f"`e2e_scale.protocol.PAPER` ({len(protocol.PAPER)} settings, each with the paper's section) and "
        "from the machines its runs trained on. Its curves measure this protocol, not the paper's."
    )
    if not table["why"].astype(bool).any():  # no reasons given (report.protocol_why): no empty column
        table = table.drop(columns="why")
    d.table(table)


def dataset_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "1. Dataset and ODD")
    gen = s.data.get("generate")
    val = summary(s.data["validate"])
    if gen is not None:
        g = summary(gen)
        d.p(
            f"Synthetic world: {num(g.get('hours'))} h of driving, {num(g.get('distance_km'), 1)} km, "
            f"{g.get('sessions')} sessions, {g.get('frames')} camera frames, {g.get('regions')} regions in "
            f"{g.get('countries')} countries (hub regions: {', '.join(g.get('hub_regions', [])) or '–'})."
        )
        rows = []
        for dim, key in (
            ("road type", "road_type_mix"),
            ("daylight", "daylight_mix"),
            ("surface", "surface_mix"),
        ):
            target = g.get("targets", {}).get(key, {})
            for cat, share in g.get(key, {}).items():
                rows.append(
                    {"dimension": dim, "class": cat, "share": pct(share), "target": pct(target.get(cat))}
                )
        if rows:
            d.p("ODD of the generated driving against the paper's target mix (§3.2):")
            d.table(pd.DataFrame(rows))
        w.copy_figures(gen, GENERATE_FIGURES)
    d.p(
        f"Validation (`{s.data['validate'].path}`): {val.get('usable_sessions')} of {val.get('sessions')} "
        f"sessions usable, {val.get('quarantined_sessions')} quarantined; defects by check: "
        f"{', '.join(f'{k} {v}' for k, v in (val.get('defects_by_check') or {}).items()) or 'none'}."
    )
    _split(w, s)
    _labels(w, s)
    _ladder(w, s)


def _split(w: Writer, s: Study) -> None:
    d = w.doc
    split = s.data["split"]
    sp = summary(split)
    d.h(3, "1.1 Geofenced split")
    audit = sp.get("audit", {})
    d.p(
        f"{sp.get('sessions')} sessions ({num(sp.get('hours'))} h) in {sp.get('clusters')} clusters over "
        f"{sp.get('cells')} H3 cells; largest cluster {pct(sp.get('largest_cluster_share'))} of the hours; "
        f"leakage audit **{'passed' if audit.get('passed') else 'FAILED'}**."
    )
    if sp.get("degenerate"):  # published anyway with split.allow_degenerate=true
        d.p(f"**Degenerate split, published with split.allow_degenerate=true:** {sp['degenerate']}")
    rows = [
        {
            "split": name,
            "hours": num(v["hours"], 4),
            "share": pct(v["share"]),
            "target": pct(v["target_share"]),
            "sessions": v["sessions"],
            "clusters": v["clusters"],
            **{f"TV {k}": num(t, 4) for k, t in v.get("tv", {}).items()},
        }
        for name, v in sp.get("splits", {}).items()
    ]
    d.table(pd.DataFrame(rows))
    d.h(3, "1.2 ODD per split")
    odd = registry.reader_of(split).odd_report() if split.complete else pd.DataFrame()
    if not odd.empty:
        wide = odd.pivot_table(index=["dimension", "category"], columns="group", values="share", sort=False)
        target = odd.groupby(["dimension", "category"], sort=False)["target"].first()
        table = pd.DataFrame({"dimension": [i[0] for i in wide.index], "class": [i[1] for i in wide.index]})
        table["target"] = [pct(target.loc[i]) for i in wide.index]
        for col in [c for c in ("train", "val", "test") if c in wide.columns]:
            table[col] = [pct(v) for v in wide[col]]
        d.table(table)
    w.copy_figures(split, SPLIT_FIGURES)


def _labels(w: Writer, s: Study) -> None:
    d = w.doc
    label = s.data["label"]
    lb = summary(label)
    d.h(3, "1.3 Action labels")
    states = (
        f"{lb['states_labelled']} of {lb['states']} ego states labelled at {lb.get('state_rate_hz')} Hz "
        f"(the action mix below counts states), "
        if "states" in lb
        else ""
    )
    d.p(
        f"{states}{lb.get('frames_labelled')} of {lb.get('frames')} camera frames labelled; turn-angle "
        f"agreement {pct(lb['turn_angle_agreement']) if lb.get('turn_angle_agreement') is not None else '–'} "
        f"over {lb.get('turns_checked')} voted turns; {lb.get('imputed_lateral_links', 0)} lateral links "
        f"imputed, {lb.get('dropped_references', 0)} references to lanes outside a map dropped."
    )
    counts = lb.get("action_counts", {})
    mix = lb.get("action_mix", {})
    if counts:
        d.table(
            pd.DataFrame(
                [
                    {
                        "action": a,
                        "states" if "states" in lb else "frames": n,
                        "share": pct(mix.get(a, np.nan)),
                    }
                    for a, n in counts.items()
                ]
            )
        )
    w.copy_figures(label, LABEL_FIGURES)


def _ladder(w: Writer, s: Study) -> None:
    d = w.doc
    ms = s.data["make-splits"]
    d.h(3, "1.4 Training ladder")
    lad = registry.reader_of(ms).table() if ms.complete else pd.DataFrame()
    if not lad.empty:
        cols = {"name": "rung", "hours": "hours", "segments": "segments", "sessions": "sessions"}
        table = lad[list(cols)].rename(columns=cols)
        table["hours"] = table["hours"].map(lambda v: num(v, 4))
        for c in [c for c in lad.columns if c.startswith("tv_")]:
            table[c.replace("tv_", "TV ")] = lad[c].map(lambda v: num(v, 4))
        d.table(table)
    m = summary(ms)
    d.p(
        f"Cumulative and nested ({'yes' if m.get('nested') else 'NO'}); train pool "
        f"{num(m.get('train_pool_hours'), 4)} h; val {num(m.get('val_hours'), 4)} h, test "
        f"{num(m.get('test_hours'), 4)} h shared by every rung."
    )
    w.copy_figure(ms, "ladder_odd.png", "ODD mix of every rung against the target")


def schedules_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "2. Training schedules (Figure 3)")
    plan = s.optional["plan"]
    if not plan.complete:
        d.p(f"Not built: the compute plan comes from `{plan.build_command}`.")
        return
    table = registry.reader_of(plan).table()
    ps = summary(plan)
    d.p(
        f"Sample-steps and GPU-hours of the ladder {hours(table['hours'].min())} … "
        f"{hours(table['hours'].max())} h under three epoch schedules, at {ps.get('samples_per_s')} "
        f"samples/s per GPU and {ps.get('gpus')} GPUs per run (the `plan` section)."
    )
    wide = table.pivot_table(index="hours", columns="schedule", values=["epochs", "gpu_hours"], sort=False)
    out = pd.DataFrame({"rung (h)": [hours(h) for h in wide.index]})
    for metric, sched in wide.columns:
        unit = "epochs" if metric == "epochs" else "GPU-h"
        out[f"{sched.replace('_', ' ')} [{unit}]"] = [num(v, 1) for v in wide[(metric, sched)]]
    d.table(out)
    totals = table.groupby("schedule", sort=False)[["sample_steps", "gpu_hours", "wall_hours"]].sum()
    d.table(
        pd.DataFrame(
            {
                "schedule": [i.replace("_", " ") for i in totals.index],
                "sample-steps": [f"{v:.3e}" for v in totals["sample_steps"]],
                "GPU-hours": [num(v, 1) for v in totals["gpu_hours"]],
                "wall hours": [num(v, 1) for v in totals["wall_hours"]],
            }
        )
    )
    w.copy_figure(plan, "schedules.png", "Figure 3: total compute per rung under the three schedules")
