"""`e2e-scale plan`: what a ladder costs to train under three epoch schedules (paper §5.1, Figure 3).

For a ladder (``plan.min_hours`` .. ``plan.max_hours``, the paper's 16-8192 h by default) and a measured
throughput (``plan.samples_per_s`` per GPU), the sample-steps, GPU-hours and wall-clock hours of every
rung and of the whole sweep under constant epochs, constant compute and the linearly decreasing schedule:
``plan.csv``, ``plan.md`` and ``schedules.png`` (Figure 3), with the sweep totals in the manifest.

It also projects the data stages (generate .. make-splits, sample building) to ``plan.project_hours``
(8,192 h) on a node of ``plan.node_cores`` (64) cores: from a ``benchmarks/scale.py`` table
(``plan.scale_table``) when given, else from the measurement shipped with the package
(``logs/scale_measured.json``: the bounded-memory stages at 10, 100 and 1,000 h);
``data_projection.csv`` and a section of ``plan.md`` say which.
"""

from __future__ import annotations

import hashlib
import logging
import sys
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.geo import ladder
from e2e_scale.stages._runner import run_stage
from e2e_scale.stages.contract import Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult
from e2e_scale.training import schedule

log = logging.getLogger(__name__)

LABELS = {
    "constant_epochs": "(a) constant epochs",
    "constant_compute": "(b) constant compute",
    "linear_decreasing": "(c) linearly decreasing",
}


def plan_table(cfg: DictConfig) -> pd.DataFrame:
    p = cfg.plan
    lo = float(cfg.ladder.min_hours if p.min_hours is None else p.min_hours)
    hi = float(cfg.ladder.max_hours if p.max_hours is None else p.max_hours)
    return schedule.compute_plan(
        ladder.ladder_sizes(lo, hi),
        float(p.frames_per_hour),
        float(p.base_epochs),
        float(p.samples_per_s),
        int(p.gpus),
        p.constant_epochs,
        p.constant_compute_samples,
    )


def figure(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for sched, g in table.groupby("schedule", sort=False):
        ax.plot(g["hours"], g["sample_steps"], "o-", label=LABELS[sched])
    ax.set(xscale="log", yscale="log", xlabel="dataset size [h]", ylabel="total compute [sample-steps]")
    ax.set_xticks(sorted(table["hours"].unique()), [f"{h:g}" for h in sorted(table["hours"].unique())])
    ax.tick_params(axis="x", labelsize=7, rotation=45)
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def data_projection(cfg: DictConfig) -> tuple[pd.DataFrame, str]:
    """The data stages at ``plan.project_hours`` on ``plan.node_cores`` cores; where the figures are from."""
    from e2e_scale.logs import scale_cost

    p = cfg.plan
    if p.project_hours <= 0 or p.node_cores < 1:
        raise UserError("plan.project_hours must be > 0 and plan.node_cores >= 1")
    if p.scale_table is None:
        rows, source = scale_cost.measured_rows()
    else:
        path = Path(p.scale_table)
        if not path.is_file():
            raise UserError(
                f"plan.scale_table={path}: no such file; write it with benchmarks/scale.py --out {path}"
            )
        try:
            rows, source = scale_cost.read_scale_table(path)
        except (ValueError, KeyError) as e:
            raise UserError(f"plan.scale_table={path}: not a benchmarks/scale.py table ({e})") from None
    return scale_cost.project(rows, float(p.project_hours), int(p.node_cores)), source


def projection_lines(proj: pd.DataFrame, source: str, cfg: DictConfig) -> list[str]:
    p = cfg.plan
    lines = [
        "",
        f"## Data stages at {p.project_hours:,.0f} h on a {p.node_cores}-core node",
        "",
        f"Fixed + per-hour costs (a + b * hours) fitted per stage, {source}; the exponents are the "
        "log-log slopes over the measured sizes. Per-session stages use every core, the others one; "
        "peak RSS is per process. The figures are those of the worlds measured (benchmarks/scale.py: "
        "pose-dense, one frame per 10 min): rendering every frame adds its own cost on top.",
        "",
        "| stage | measured at [h] | exponent CPU | exponent RSS | CPU s per hour | CPU-hours | cores | "
        "wall hours | peak RSS per process [GB] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r.stage} | {r.measured_hours} | {r.exponent_cpu:.2f} | {r.exponent_rss:.2f} | "
        f"{r.cpu_s_per_hour:.2f} | {r.cpu_hours:,.1f} | {r.cores_used} | {r.wall_hours:,.2f} | "
        f"{r.peak_rss_gb_per_process:,.1f} |"
        for r in proj.itertuples()
    ]
    lines.append(f"| total | | | | | {proj['cpu_hours'].sum():,.1f} | | {proj['wall_hours'].sum():,.2f} | |")
    return lines


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    table = plan_table(cfg)
    proj, source = data_projection(cfg)
    proj.to_csv(out / "data_projection.csv", index=False)
    table.to_csv(out / "plan.csv", index=False)
    wide = table.pivot_table(index="hours", columns="schedule", values=["epochs", "gpu_hours"])
    wide.columns = [f"{a} {b}" for a, b in wide.columns]
    lines = ["| hours | " + " | ".join(wide.columns) + " |", "|---" * (len(wide.columns) + 1) + "|"]
    lines += [f"| {h:g} | " + " | ".join(f"{v:,.1f}" for v in row) + " |" for h, row in wide.iterrows()]
    totals = table.groupby("schedule", sort=False)[["sample_steps", "gpu_hours", "wall_hours"]].sum()
    lines += ["", "| schedule | sample-steps | GPU-hours | wall hours |", "|---|---|---|---|"]
    lines += [
        f"| {s} | {r.sample_steps:.3e} | {r.gpu_hours:,.1f} | {r.wall_hours:,.1f} |"
        for s, r in totals.iterrows()
    ]
    lines += projection_lines(proj, source, cfg)
    (out / "plan.md").write_text("\n".join(lines) + "\n")
    figure(table, out / "schedules.png")
    summary = {
        "samples_per_s": float(cfg.plan.samples_per_s),
        "gpus": int(cfg.plan.gpus),
        "sweep_gpu_hours": {s: round(float(r.gpu_hours), 2) for s, r in totals.iterrows()},
        "sweep_sample_steps": {s: float(r.sample_steps) for s, r in totals.iterrows()},
        "data_projection": {
            "hours": float(cfg.plan.project_hours),
            "node_cores": int(cfg.plan.node_cores),
            "source": source,
            "wall_hours": round(float(proj["wall_hours"].sum()), 3),
            "peak_rss_gb_per_process": round(float(proj["peak_rss_gb_per_process"].max()), 2),
        },
    }
    return BuildResult(counts={"rungs": int(table["hours"].nunique())}, summary=summary)


class PlanReader(Reader):
    """The compute plan: sample-steps, GPU-hours and wall hours per rung and schedule."""

    def table(self) -> pd.DataFrame:
        return pd.read_csv(self.path / "plan.csv")

    def markdown(self) -> str:
        return (self.path / "plan.md").read_text()

    def data_projection(self) -> pd.DataFrame:
        """The data stages' projected CPU hours, wall hours and peak RSS per stage."""
        return pd.read_csv(self.path / "data_projection.csv")


class ComputePlan(Stage):
    name = "plan"
    help = "sample-steps and GPU-hours of a ladder under three epoch schedules"
    reader = PlanReader
    optional = True
    schema_version = 2  # 2: plan.csv and data_projection.csv (the data stages at plan.project_hours)

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        p = section(cfg.plan)
        if p.get("scale_table") is not None and Path(p["scale_table"]).is_file():  # its figures, not its name
            p["scale_table"] = hashlib.sha1(Path(p["scale_table"]).read_bytes()).hexdigest()
        p["min_hours"] = float(cfg.ladder.min_hours if p["min_hours"] is None else p["min_hours"])
        p["max_hours"] = float(cfg.ladder.max_hours if p["max_hours"] is None else p["max_hours"])
        return f"{p['min_hours']:g}h-{p['max_hours']:g}h", p

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.pipeline.plan)

    def run(self, cfg: DictConfig) -> Path:
        built = run_stage(cfg, "plan", build)
        sys.stdout.write(built.markdown())
        log.info("plan: %s", built.path)
        return built.path


STAGE = ComputePlan()
