"""`e2e-scale report`: the whole study in one document, every stage's tables and figures in the paper's order.

Gathers the study's artifacts through the store (:mod:`e2e_scale.study`: data stages, plan, every run of the
grid, fit-laws, closed-loop) and writes ``report.md`` and a self-contained ``report.html`` (figures
inlined as base64) into its artifact, with the figures it shows copied under ``figures/``; the latest
report of a root is also at ``<root>/report/report.md|html``. Dataset and ODD (Figure 2, ODD per split,
speed and action-distance histograms), schedules (Figure 3), open-loop FDE per rung against the
constant-velocity baseline, scaling curves per action type and backbone (Figure 1), estimator selection,
Tables 1-3, extrapolation, number of points, model size and cameras, closed-loop MDBF against hours, then
the hardware and wall time of every stage. The data stages and fit-laws are required (a one-line error
names the command); a missing optional part (plan, closed-loop) is a line with the command that builds it.
The last section (hardware, wall time, build date) is the only one that changes between identical runs.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import os
import re
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from e2e_scale import __version__, study_figures
from e2e_scale.laws.data import METRIC_LABELS, SCENARIO_LABELS, SCENARIO_ORDER
from e2e_scale.laws.report import SECTIONS as FIT_SECTIONS
from e2e_scale.markdown import markdown_table
from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.stages.registry import build_command, current_overrides
from e2e_scale.store import MANIFEST, Artifact, BuildResult, git_revision, host_record
from e2e_scale.study import Run, Study, find, fitted_law, profile_name

log = logging.getLogger(__name__)

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
FIGURES = "figures"
#: stages in pipeline order, for the wall-time table
STAGE_ORDER = (
    "generate",
    "validate",
    "split",
    "label",
    "make-splits",
    "plan",
    "frame-cache",
    "train",
    "evaluate",
    "fit-laws",
    "closed-loop",
)
_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


# ---- a small document model: one source, Markdown and HTML out ---------------------------------------------
@dataclass
class Block:
    kind: str  # h | p | list | table | image
    value: Any
    level: int = 0


@dataclass
class Doc:
    """Headings, paragraphs, bullet lists, tables and images, rendered to Markdown and to HTML."""

    blocks: list[Block] = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append(Block("h", text, level))

    def p(self, text: str) -> None:
        self.blocks.append(Block("p", text))

    def bullets(self, items: Iterable[str]) -> None:
        items = list(items)
        if items:
            self.blocks.append(Block("list", items))

    def table(self, df: pd.DataFrame) -> None:
        self.blocks.append(Block("table", df))

    def image(self, rel: str, caption: str) -> None:
        """``rel``: the image's path relative to the report's folder."""
        self.blocks.append(Block("image", (rel, caption)))

    def images(self) -> list[str]:
        return [b.value[0] for b in self.blocks if b.kind == "image"]

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b.kind == "h":
                out.append(f"{'#' * b.level} {b.value}")
            elif b.kind == "p":
                out.append(b.value)
            elif b.kind == "list":
                out.append("\n".join(f"- {i}" for i in b.value))
            elif b.kind == "table":
                out.append(markdown_table(b.value).rstrip("\n"))
            elif b.kind == "image":
                rel, caption = b.value
                alt = caption.replace("[", "(").replace("]", ")")  # units like [m] would end the alt text
                out.append(f"![{alt}]({rel})\n\n*{caption}*")
        return "\n\n".join(out) + "\n"

    def html(self, base: Path, title: str) -> str:
        """One self-contained page: every image read from ``base`` and inlined as a data URI."""
        body = []
        for b in self.blocks:
            if b.kind == "h":
                anchor = re.sub(r"[^a-z0-9]+", "-", b.value.lower()).strip("-")
                body.append(f'<h{b.level} id="{anchor}">{inline_html(b.value)}</h{b.level}>')
            elif b.kind == "p":
                body.append(f"<p>{inline_html(b.value)}</p>")
            elif b.kind == "list":
                body.append("<ul>" + "".join(f"<li>{inline_html(i)}</li>" for i in b.value) + "</ul>")
            elif b.kind == "table":
                body.append(table_html(b.value))
            elif b.kind == "image":
                rel, caption = b.value
                path = base / rel
                data = base64.b64encode(path.read_bytes()).decode("ascii")
                mime = _MIME.get(path.suffix.lower(), "application/octet-stream")
                body.append(
                    f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(caption)}">'
                    f"<figcaption>{inline_html(caption)}</figcaption></figure>"
                )
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>\n<body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )


_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:0.8em 0;font-size:0.85em}"
    "th,td{border:1px solid #ccc;padding:0.25em 0.55em;text-align:left}th{background:#f2f2f2}"
    "figure{margin:1em 0}img{max-width:100%}figcaption{font-size:0.85em;color:#555}"
    "code{background:#f4f4f4;padding:0 0.2em}h2{border-bottom:1px solid #ddd;padding-bottom:0.2em}"
)
_INLINE = re.compile(r"`([^`]+)`|\*\*([^*]+)\*\*|\*([^*]+)\*")


def inline_html(text: str) -> str:
    """Markdown's inline code, bold and italics as HTML; everything else escaped."""
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[pos : m.start()]))
        code, bold, italic = m.groups()
        if code is not None:
            out.append(f"<code>{html.escape(code)}</code>")
        elif bold is not None:
            out.append(f"<strong>{html.escape(bold)}</strong>")
        else:
            out.append(f"<em>{html.escape(italic)}</em>")
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def table_html(df: pd.DataFrame) -> str:
    if df.empty:
        return "<p><em>(no rows)</em></p>"
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    rows = "".join(
        "<tr>" + "".join(f"<td>{inline_html(str(v))}</td>" for v in row) + "</tr>"
        for row in df.itertuples(index=False)
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def parse_markdown_table(text: str) -> pd.DataFrame:
    """The rows of a GitHub Markdown table (as :func:`markdown_table` writes it); empty for "no rows"."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip().startswith("|")]
    if len(lines) < 2:
        return pd.DataFrame()

    def cells(line: str) -> list[str]:
        parts = re.split(r"(?<!\\)\|", line.strip()[1:-1])
        return [p.strip().replace("\\|", "|") for p in parts]

    header = cells(lines[0])
    rows = [cells(ln) for ln in lines[2:]]
    return pd.DataFrame([r + [""] * (len(header) - len(r)) for r in rows], columns=header)


def write_atomic(path: Path, text: str) -> None:
    """Write through a temporary file and ``os.replace``: a reader never sees half a report."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ---- formatting --------------------------------------------------------------------------------------------
def _num(v: Any, digits: int = 3) -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if np.isnan(f):
        return "–"
    return f"{f:,.{digits}f}" if abs(f) >= 1 or f == 0 else f"{f:.{digits}g}"


def _pct(v: Any) -> str:
    try:
        return f"{100 * float(v):.1f} %"
    except (TypeError, ValueError):
        return str(v)


def _mean_sd(values: pd.Series, digits: int = 3) -> str:
    v = values.dropna().to_numpy(float)
    if not len(v):
        return "–"
    if len(v) == 1:
        return _num(v[0], digits)
    return f"{_num(v.mean(), digits)} ± {_num(v.std(ddof=1), digits)}"


def _hours(h: float) -> str:
    return f"{h:g}"


def _mdbf_text(row: pd.Series) -> str:
    if np.isnan(row["estimate"]):
        return f"≥ {_num(row['lower'])} (no failure)"
    return f"{_num(row['estimate'])} [{_num(row['lower'])}, {_num(row['upper'])}]"


# ---- the report --------------------------------------------------------------------------------------------
class Writer:
    """The document being written and the artifact folder its figures are copied into."""

    def __init__(self, out: Path, dpi: int) -> None:
        self.out = out
        self.dpi = dpi
        self.doc = Doc()
        (out / FIGURES).mkdir(parents=True, exist_ok=True)

    def copy_figure(self, art: Artifact, name: str, caption: str, prefix: str = "") -> bool:
        """Copy ``name`` of a finished artifact into figures/ and show it; False when it was not written."""
        src = art.path / name
        if not src.is_file():
            return False
        dest = f"{prefix or art.stage}-{Path(name).name}"
        shutil.copyfile(src, self.out / FIGURES / dest)
        self.doc.image(f"{FIGURES}/{dest}", caption)
        return True

    def own_figure(self, path: Path | None, caption: str) -> None:
        if path is not None and path.is_file():
            self.doc.image(f"{FIGURES}/{path.name}", caption)

    def fig_path(self, name: str) -> Path:
        return self.out / FIGURES / name


def _summary(art: Artifact) -> dict[str, Any]:
    return json.loads((art.path / MANIFEST).read_text()).get("summary", {})


def _sample_runs(runs: Sequence[Run], k: int) -> list[Run]:
    """Up to k runs of the first backbone/cameras/seed: smallest, middle and largest rung."""
    if not runs or k <= 0:
        return []
    first = runs[0]
    same = sorted(
        (r for r in runs if (r.backbone, r.cameras, r.seed) == (first.backbone, first.cameras, first.seed)),
        key=lambda r: r.hours,
    )
    idx = sorted({round(i) for i in np.linspace(0, len(same) - 1, min(k, len(same)))})
    return [same[i] for i in idx]


def header(w: Writer, cfg: DictConfig, s: Study) -> None:
    d = w.doc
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
            f"`{build_command('pipeline', s.overrides)}`)."
        )
    d.p(f"Rebuild this report with `{build_command('report', s.overrides)}`.")


def dataset_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "1. Dataset and ODD")
    gen = s.data.get("generate")
    val = _summary(s.data["validate"])
    if gen is not None:
        g = _summary(gen)
        d.p(
            f"Synthetic world: {_num(g.get('hours'))} h of driving, {_num(g.get('distance_km'), 1)} km, "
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
                    {"dimension": dim, "class": cat, "share": _pct(share), "target": _pct(target.get(cat))}
                )
        if rows:
            d.p("ODD of the generated driving against the paper's target mix (§3.2):")
            d.table(pd.DataFrame(rows))
        w.copy_figure(
            gen,
            "contact_sheet.png",
            "Figure 2: sample front-camera frames with the ground-truth 3 s trajectory overlaid",
        )
        w.copy_figure(gen, "regions.png", "Regions of the synthetic world: lanes and driven sessions")
    d.p(
        f"Validation (`{s.data['validate'].path}`): {val.get('usable_sessions')} of {val.get('sessions')} "
        f"sessions usable, {val.get('quarantined_sessions')} quarantined; defects by check: "
        f"{', '.join(f'{k} {v}' for k, v in (val.get('defects_by_check') or {}).items()) or 'none'}."
    )
    split = s.data["split"]
    sp = _summary(split)
    d.h(3, "1.1 Geofenced split")
    audit = sp.get("audit", {})
    d.p(
        f"{sp.get('sessions')} sessions ({_num(sp.get('hours'))} h) in {sp.get('clusters')} clusters over "
        f"{sp.get('cells')} H3 cells; largest cluster {_pct(sp.get('largest_cluster_share'))} of the hours; "
        f"leakage audit **{'passed' if audit.get('passed') else 'FAILED'}**."
    )
    rows = [
        {
            "split": name,
            "hours": _num(v["hours"], 4),
            "share": _pct(v["share"]),
            "target": _pct(v["target_share"]),
            "sessions": v["sessions"],
            "clusters": v["clusters"],
            **{f"TV {k}": _num(t, 4) for k, t in v.get("tv", {}).items()},
        }
        for name, v in sp.get("splits", {}).items()
    ]
    d.table(pd.DataFrame(rows))
    d.h(3, "1.2 ODD per split")
    odd_path = split.path / "odd_report.parquet"
    if odd_path.is_file():
        odd = pd.read_parquet(odd_path)
        wide = odd.pivot_table(index=["dimension", "category"], columns="group", values="share", sort=False)
        target = odd.groupby(["dimension", "category"], sort=False)["target"].first()
        table = pd.DataFrame({"dimension": [i[0] for i in wide.index], "class": [i[1] for i in wide.index]})
        table["target"] = [_pct(target.loc[i]) for i in wide.index]
        for col in [c for c in ("train", "val", "test") if c in wide.columns]:
            table[col] = [_pct(v) for v in wide[col]]
        d.table(table)
    w.copy_figure(split, "odd_report.png", "ODD mix per split (black: the target)")
    w.copy_figure(split, "map.png", "Sessions coloured by split")
    w.copy_figure(split, "cluster_sizes.png", "Session-cluster sizes")
    label = s.data["label"]
    lb = _summary(label)
    d.h(3, "1.3 Action labels")
    d.p(
        f"{lb.get('frames_labelled')} of {lb.get('frames')} frames labelled; turn-angle agreement "
        f"{_pct(lb['turn_angle_agreement']) if lb.get('turn_angle_agreement') is not None else '–'} "
        f"over {lb.get('turns_checked')} voted turns."
    )
    counts = lb.get("action_counts", {})
    mix = lb.get("action_mix", {})
    if counts:
        d.table(
            pd.DataFrame(
                [{"action": a, "frames": n, "share": _pct(mix.get(a, np.nan))} for a, n in counts.items()]
            )
        )
    w.copy_figure(label, "speed_distribution.png", "Speed distribution of the ego vehicle (appendix)")
    w.copy_figure(label, "action_distance_distribution.png", "Distribution of the action distance (appendix)")
    w.copy_figure(label, "turn_alignment.png", "Turn angle alignment: local tangents against lanelet chords")
    ms = s.data["make-splits"]
    d.h(3, "1.4 Training ladder")
    lad_path = ms.path / "ladder.parquet"
    if lad_path.is_file():
        lad = pd.read_parquet(lad_path)
        cols = {"name": "rung", "hours": "hours", "segments": "segments", "sessions": "sessions"}
        table = lad[list(cols)].rename(columns=cols)
        table["hours"] = table["hours"].map(lambda v: _num(v, 4))
        for c in [c for c in lad.columns if c.startswith("tv_")]:
            table[c.replace("tv_", "TV ")] = lad[c].map(lambda v: _num(v, 4))
        d.table(table)
    m = _summary(ms)
    d.p(
        f"Cumulative and nested ({'yes' if m.get('nested') else 'NO'}); train pool "
        f"{_num(m.get('train_pool_hours'), 4)} h; val {_num(m.get('val_hours'), 4)} h, test "
        f"{_num(m.get('test_hours'), 4)} h shared by every rung."
    )
    w.copy_figure(ms, "ladder_odd.png", "ODD mix of every rung against the target")


def schedules_section(w: Writer, s: Study) -> None:
    d = w.doc
    d.h(2, "2. Training schedules (Figure 3)")
    plan = s.optional["plan"]
    if not plan.complete:
        d.p(f"Not built: the compute plan comes from `{plan.build_command}`.")
        return
    table = pd.read_csv(plan.path / "plan.csv")
    ps = _summary(plan)
    d.p(
        f"Sample-steps and GPU-hours of the ladder {_hours(table['hours'].min())} … "
        f"{_hours(table['hours'].max())} h under three epoch schedules, at {ps.get('samples_per_s')} "
        f"samples/s per GPU and {ps.get('gpus')} GPUs per run (the `plan` section)."
    )
    wide = table.pivot_table(index="hours", columns="schedule", values=["epochs", "gpu_hours"], sort=False)
    out = pd.DataFrame({"rung (h)": [_hours(h) for h in wide.index]})
    for metric, sched in wide.columns:
        unit = "epochs" if metric == "epochs" else "GPU-h"
        out[f"{sched.replace('_', ' ')} [{unit}]"] = [_num(v, 1) for v in wide[(metric, sched)]]
    d.table(out)
    totals = table.groupby("schedule", sort=False)[["sample_steps", "gpu_hours", "wall_hours"]].sum()
    d.table(
        pd.DataFrame(
            {
                "schedule": [i.replace("_", " ") for i in totals.index],
                "sample-steps": [f"{v:.3e}" for v in totals["sample_steps"]],
                "GPU-hours": [_num(v, 1) for v in totals["gpu_hours"]],
                "wall hours": [_num(v, 1) for v in totals["wall_hours"]],
            }
        )
    )
    w.copy_figure(plan, "schedules.png", "Figure 3: total compute per rung under the three schedules")


def _open_loop(s: Study, split: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    m = s.metrics()
    b = s.baseline()
    return m[m["split"] == split], b[b["split"] == split] if len(b) else b


def open_loop_section(w: Writer, s: Study, split: str, sample_runs: int) -> None:
    d = w.doc
    d.h(2, "3. Open-loop results per rung")
    metrics, base = _open_loop(s, split)
    d.h(3, "FDE per rung vs constant-velocity baseline")
    if metrics.empty:
        d.p("No evaluated run yet.")
        return
    d.p(
        "Mean over seeds (± standard deviation where a rung has several). The constant-velocity baseline "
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
            "rung (h)": _hours(h),
            "backbone": b,
            "cameras": int(c),
            "seeds": g["seed"].nunique(),
        }
        for metric, label in (("fde", "FDE [m]"), ("ade", "ADE [m]"), ("mr", "MR@2m")):
            row[label] = _mean_sd(g.loc[g["metric"] == metric, "value"])
        if len(base):
            gb = base[(base["scenario"] == "all") & (base["hours"] == h) & (base["backbone"] == b)]
            gb = gb[gb["cameras"] == c]
            cv = gb.loc[gb["metric"] == "fde", "value"].mean()
            fde = g.loc[g["metric"] == "fde", "value"].mean()
            row["CV FDE [m]"] = _num(cv)
            row["CV ADE [m]"] = _num(gb.loc[gb["metric"] == "ade", "value"].mean())
            row["CV MR@2m"] = _num(gb.loc[gb["metric"] == "mr", "value"].mean())
            row["FDE / CV"] = _num(fde / cv) if cv and not np.isnan(cv) else "–"
            row["beats CV"] = "✓" if fde < cv else "✗"
        else:
            row["CV FDE [m]"] = "n/a"
        rows.append(row)
    d.table(pd.DataFrame(rows))
    d.h(3, "FDE per action type")
    fde = metrics[(metrics["metric"] == "fde") & metrics["scenario"].isin(SCENARIO_ORDER)]
    wide = fde.groupby(["hours", "backbone", "cameras", "scenario"])["value"].mean().unstack("scenario")
    table = pd.DataFrame(
        {
            "rung (h)": [_hours(i[0]) for i in wide.index],
            "backbone": [i[1] for i in wide.index],
            "cameras": [int(i[2]) for i in wide.index],
        }
    )
    for sc in [x for x in SCENARIO_ORDER if x in wide.columns]:
        table[f"{SCENARIO_LABELS.get(sc, sc)} FDE [m]"] = [_num(v) for v in wide[sc]]
    d.table(table)
    for r in _sample_runs(s.evaluated(), sample_runs):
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
    tables = s.fit_tables()
    points = s.fit_points()
    metric = str(s.cfg.fit_laws.metric).lower()
    if not points.empty and "metric" in points:
        points = points[points["metric"] == metric]
    if "split" in points:
        points = points[points["split"] == split]
    laws = (
        _laws(tables.get("table2", pd.DataFrame())) if not tables.get("table2", pd.DataFrame()).empty else {}
    )
    unit = METRIC_LABELS.get(metric, metric.upper()) + (" [m]" if metric in ("fde", "ade") else "")
    path = study_figures.scaling_by_action(
        points, laws, w.fig_path("study-scaling_by_action.png"), unit, w.dpi
    )
    w.own_figure(
        path,
        f"{unit} against training hours per action type and backbone, with the law fit-laws chose for each "
        "(Table 2), extended ×4 beyond the largest rung",
    )
    if path is None:
        d.p("No fitted points.")
    fit = s.fit_laws
    figs = sorted((fit.path / "figures").glob("model_size_*.png")) if fit else []
    for p in figs:
        w.copy_figure(
            fit, f"figures/{p.name}", f"Figure 1 (fit-laws): both backbones per action type, {p.stem}"
        )
    if not figs:
        why = "; ".join(t.removeprefix("**skipped** ") for t in _skipped(s, "model_size"))
        d.p(f"No two-backbone figure: fit-laws skipped the model-size comparison ({why or 'one backbone'}).")


def _skipped(s: Study, step: str) -> list[str]:
    out = []
    for text in s.fit_summary().get("skipped", []):
        name, _, rest = str(text).partition(" ")
        if name == step:
            out.append(f"**skipped** {rest}")
    return out


def _fit_report_list(fit: Artifact, heading: str) -> list[str]:
    """The bullets under ``## <heading>`` in fit-laws' report.md (its warnings and interval notes)."""
    path = fit.path / "report.md"
    if not path.is_file():
        return []
    items, inside = [], False
    for line in path.read_text().splitlines():
        if line.startswith("## "):
            inside = line[3:].strip() == heading
            continue
        if inside and line.startswith("- "):
            items.append(line[2:])
    return items


#: fit-laws' sections in the order the report shows them (the estimator comparison is the selection's figure)
FIT_ORDER = (
    "selection",
    "comparison",
    "table1",
    "table2",
    "table3",
    "extrapolation",
    "points",
    "model_size",
    "cameras",
)


def fit_sections(w: Writer, s: Study) -> None:
    d = w.doc
    fit = s.fit_laws
    assert fit is not None
    f = s.cfg.fit_laws
    b = f.bootstrap
    d.h(2, "5. Scaling laws (fit-laws)")
    source = f"`{f.input}`" if f.input else f"the grid's evaluate runs (`{fit.path / 'points.csv'}`)"
    d.p(
        f"fit-laws artifact `{fit.path}`, fitted on {source}. Primary metric {str(f.metric).upper()} "
        f"on the {f.split} split; intervals: "
        + (
            f"{float(b.level):.0%} percentile bootstrap, {b.replicates} replicates ({b.method} resampling)."
            if int(b.replicates) > 0
            else "none (fit_laws.bootstrap.replicates=0)."
        )
    )
    warnings = _fit_report_list(fit, "Warnings")
    if warnings:
        d.p("Warnings of the fit:")
        d.bullets(warnings)
    titles = dict(FIT_SECTIONS)
    figures = sorted((fit.path / "figures").glob("*.png"))
    for k, name in enumerate(FIT_ORDER, 1):
        title = titles[name]
        d.h(3, f"5.{k} {title.split('. ', 1)[-1]}")
        md = fit.path / "tables" / f"{name}.md"
        table = parse_markdown_table(md.read_text()) if md.is_file() else pd.DataFrame()
        if not table.empty:
            d.table(table)
        skipped = _skipped(s, name)
        if skipped:
            d.bullets(skipped)
        elif table.empty:
            d.p("_(no rows)_")
        for p in (fp for fp in figures if fp.stem.startswith(f"{name}_")):
            w.copy_figure(fit, f"figures/{p.name}", f"fit-laws: {p.stem}")
    notes = _fit_report_list(fit, "Interval notes")
    if notes:
        d.h(3, "Interval notes")
        d.bullets(notes)


def closed_loop_section(w: Writer, s: Study, split: str, sample_runs: int) -> None:
    d = w.doc
    d.h(2, "6. Closed loop: MDBF against training hours")
    driven = s.driven()
    keyed = [r for r in s.runs if r.closed_loop is not None]
    todo = [r for r in keyed if not r.closed_loop.complete]
    if not driven:
        if todo:
            d.p(
                f"Closed-loop not run (0 of {len(keyed)} runs driven): build one with "
                f"`{todo[0].closed_loop.build_command}`, or every run with "
                f"`{build_command('pipeline', s.overrides)}`."
            )
        else:
            d.p(f"Closed-loop not available for this config: {'; '.join(s.notes) or 'no run in the grid'}.")
        return
    mdbf = s.mdbf()
    c = s.cfg.closed_loop
    d.p(
        f"{len(driven)} of {len(keyed)} runs driven in `sim={c.sim}` ({', '.join(c.scenarios)}; "
        f"{c.instances} instance(s) of {c.length_km} km each at {c.rate_hz} Hz). A failure is the footprint "
        f"leaving the drivable area; MDBF = distance / failures with the {float(c.confidence):.0%} Poisson "
        "(Garwood) interval; a run without failure has only a lower bound."
    )
    table = pd.DataFrame(
        {
            "rung (h)": mdbf["hours"].map(_hours),
            "backbone": mdbf["backbone"],
            "cameras": mdbf["cameras"],
            "seed": mdbf["seed"],
            "scenario": mdbf["scenario"],
            "distance [km]": mdbf["distance_km"].map(_num),
            "failures": mdbf["failures"],
            "MDBF [km]": [_mdbf_text(r) for _, r in mdbf.iterrows()],
            "oracle failures": mdbf["oracle_failures"],
        }
    )
    d.table(table)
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
    for r in _sample_runs(driven, sample_runs):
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
    for stage in [st for st in STAGE_ORDER if st in set(man["stage"])]:
        g = man[man["stage"] == stage]
        rows.append(
            {
                "stage": stage,
                "artifacts": len(g),
                "wall time [s]": _num(g["build_seconds"].sum(), 1),
                "per artifact [s]": _num(g["build_seconds"].mean(), 1),
                "built on": "; ".join(sorted(set(g["machine"]))),
            }
        )
    rows.append(
        {
            "stage": "**total**",
            "artifacts": len(man),
            "wall time [s]": _num(man["build_seconds"].sum(), 1),
            "per artifact [s]": "",
            "built on": "",
        }
    )
    d.table(pd.DataFrame(rows))


def build(cfg: DictConfig, artifact: Artifact, out: Path, found: Study) -> BuildResult:
    r = cfg.report
    split = str(cfg.fit_laws.split)
    w = Writer(out, int(r.dpi))
    header(w, cfg, found)
    dataset_section(w, found)
    schedules_section(w, found)
    open_loop_section(w, found, split, int(r.sample_runs))
    scaling_section(w, found, split)
    fit_sections(w, found)
    closed_loop_section(w, found, split, int(r.sample_runs))
    hardware_section(w, found)
    (out / REPORT_MD).write_text(w.doc.markdown())
    title = f"e2e-scale study report: {profile_name(cfg, found.overrides)}"
    if r.html:
        (out / REPORT_HTML).write_text(w.doc.html(out, title))
    sections = [b.value for b in w.doc.blocks if b.kind == "h" and b.level == 2]
    counts = {
        "figures": len(w.doc.images()),
        "tables": sum(b.kind == "table" for b in w.doc.blocks),
        "artifacts": len(found.keys()),
        "runs_evaluated": len(found.evaluated()),
        "runs_driven": len(found.driven()),
    }
    return BuildResult(
        counts=counts, summary={"sections": sections, "profile": profile_name(cfg, found.overrides)}
    )


def publish_latest(path: Path, root: Path) -> tuple[Path, Path | None]:
    """Copy the artifact's report to ``<root>/report/`` (links point into the artifact's figures)."""
    md = (path / REPORT_MD).read_text().replace(f"]({FIGURES}/", f"]({path.name}/{FIGURES}/")
    top = root / "report"
    write_atomic(top / REPORT_MD, md)
    html_src = path / REPORT_HTML
    if html_src.is_file():
        write_atomic(top / REPORT_HTML, html_src.read_text())
        return top / REPORT_MD, top / REPORT_HTML
    return top / REPORT_MD, None


def run(cfg: DictConfig) -> Path:
    found = find(cfg, task_overrides())
    found.require("report")
    path = run_stage(cfg, "report", lambda c, art, tmp: build(c, art, tmp, found))
    md, page = publish_latest(path, Path(cfg.paths.root))
    log.info("report: %s%s", md, f" and {page}" if page else "")
    return path


class ReportReader(Reader):
    """The study's report: ``report.md`` and the self-contained ``report.html``."""

    @property
    def markdown_path(self) -> Path:
        return self.path / REPORT_MD


class Report(Stage):
    name = "report"
    help = "the study's report: every table and figure in the paper's order, report.md and report.html"
    volatile = True  # keyed by which artifacts of the study exist
    reader = ReportReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        found = find(cfg, current_overrides())
        found.require("report")  # one line naming the command of the first missing data stage or fit-laws
        # keyed by exactly which artifacts exist: a new evaluate or closed-loop run gives a new report
        return f"{cfg.run_name}-study", {"report": section(cfg.report), "artifacts": found.keys()}

    @property
    def inputs(self) -> tuple[Input, ...]:  # type: ignore[override]
        """The report reads every other step of the study (a stage added beside them gets a section)."""
        return tuple(
            Input(name, fan_in=True)
            for name, s in registry.stages().items()
            if name != self.name and s.produces_artifact and s.study_step
        )

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.pipeline.report)

    def run(self, cfg: DictConfig) -> Path:
        return run(cfg)


STAGE = Report()
