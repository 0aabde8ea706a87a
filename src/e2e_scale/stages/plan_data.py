"""`e2e-scale plan-data`: from the per-action laws to a data-collection plan (what to drive next, how much).

Input: fit-laws' Table 2 (the chosen law of each action type, its bootstrap replicates refitted from
fit-laws' points exactly as fit-laws made them) and the action mix of every cluster of the train pool
(split's sessions and clusters, label's actions); or ``plan_data.laws_csv`` (a laws table, e.g. this
stage's own ``laws.csv``) and, for the curated plan, ``plan_data.clusters_csv`` (cluster, hours and the
hours of each action type). Targets: ``plan_data.targets.turning=-0.05`` (or ``-5%``).
Output: ``plan.csv`` (one row per target: hours at the natural mix and curated, with intervals),
``gains.csv`` (every action's expected change under the combined plans), ``laws.csv``, ``plan.md`` (a
plain-language line per target) and ``figures/plan.png``. The algorithm is :mod:`e2e_scale.laws.plan`.

With ``pipeline.plan_check`` the plan's assumption is tested on the study: the curated rung
``plan_data.check`` (``4h-turning``: the train clusters richest in turns, the 4h rung's hours) and its
natural rung, trained and evaluated with the study's seeds (the pipeline runs them before this stage), are
read through evaluate's reader; ``check.csv`` holds each seed's test metric, the summary and plan.md the
verdict (:func:`e2e_scale.laws.curate.verdict`). Where the assumption does not hold, the plan is the
natural mix alone.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage, section
from e2e_scale.store import Artifact, BuildResult

if TYPE_CHECKING:
    from e2e_scale.laws.curate import Verdict
    from e2e_scale.laws.plan import Law
    from e2e_scale.stages.grid import RunSpec

log = logging.getLogger(__name__)

PLAN_CSV, GAINS_CSV, LAWS_CSV, PLAN_MD, FIGURE, CHECK_CSV = (
    "plan.csv",
    "gains.csv",
    "laws.csv",
    "plan.md",
    "figures/plan.png",
    "check.csv",
)


def check_rung(cfg: DictConfig) -> tuple[str, str]:
    """(natural rung, scenario) of the held-out test: ``plan_data.check``; no rung: the second-largest."""
    from e2e_scale.geo.ladder import ladder_sizes, rung_name
    from e2e_scale.laws.curate import check_scenario

    c = cfg.plan_data.check
    check_scenario(str(c.scenario), "plan_data.check.scenario")
    sizes = ladder_sizes(float(cfg.ladder.min_hours), float(cfg.ladder.max_hours))
    names = [rung_name(s) for s in sizes]
    rung = str(c.rung) if c.rung else names[max(len(names) - 2, 0)]
    if rung not in names:
        raise UserError(
            f"plan_data.check.rung={rung} is not a rung of this ladder; sizes: {', '.join(names)}"
        )
    return rung, str(c.scenario)


def check_runs(cfg: DictConfig, overrides: Sequence[str] = ()) -> list[RunSpec]:
    """The held-out test's runs: the curated rung then its natural rung, each with the test's seeds, on
    this config's backbone and camera set (the grid's own runs for the natural rung)."""
    from e2e_scale.geo.ladder import rung_name
    from e2e_scale.laws.curate import curated_name
    from e2e_scale.stages.grid import RUN_OVERRIDE_PREFIXES, RunSpec, run_config

    rung, scenario = check_rung(cfg)
    hours = float(rung.removesuffix("h"))
    seeds = cfg.plan_data.check.seeds or cfg.fit_laws.seeds or [cfg.train.seed]
    seeds = [int(x) for x in seeds]
    kept = [o for o in overrides if not o.startswith(RUN_OVERRIDE_PREFIXES)]
    backbone, cameras = str(cfg.backbone.name), str(cfg.cameras.name)
    out = []
    for name in (curated_name(rung, scenario), rung_name(hours)):
        for seed in seeds:
            extra = (
                f"dataset.name={name}",
                f"backbone={backbone}",
                f"cameras={cameras}",
                f"train.seed={seed}",
            )
            run = run_config(cfg, name, hours, backbone, cameras, seed)
            out.append(RunSpec(name, hours, backbone, cameras, seed, run, (*kept, *extra)))
    return out


def _study_laws(cfg: DictConfig) -> bool:
    return not cfg.plan_data.laws_csv


def _study_mix(cfg: DictConfig) -> bool:
    """The clusters' mix comes from the study's split and labels (not from CSVs, not for a fit-laws CSV)."""
    p = cfg.plan_data
    return not (p.laws_csv or p.clusters_csv or cfg.fit_laws.input)


def _sha1(path: str) -> str:
    file = Path(path)
    if not file.is_file():
        raise UserError(f"plan_data: {path}: no such file")
    return hashlib.sha1(file.read_bytes()).hexdigest()[:16]


def _laws(cfg: DictConfig) -> tuple[str, dict, pd.DataFrame]:
    """(group, laws by action type, the points fitted) from fit-laws or ``plan_data.laws_csv``."""
    from e2e_scale.config import to_container
    from e2e_scale.laws.plan import laws_from_table
    from e2e_scale.laws.plan_output import laws_with_replicates
    from e2e_scale.laws.settings import ProtocolSettings

    p = cfg.plan_data
    if p.laws_csv:
        table = pd.read_csv(p.laws_csv)
        group, laws = laws_from_table(table, p.group)
        return group, laws, table
    fit = registry.read("fit-laws", cfg, task_overrides())
    tables = fit.tables()
    table2 = tables.get("table2", pd.DataFrame())
    if table2.empty:
        raise UserError(f"plan-data: fit-laws artifact {fit.path} has no Table 2 (no law was fitted)")
    settings = ProtocolSettings.from_mapping(to_container(cfg.fit_laws))
    group, laws = laws_with_replicates(table2, fit.points(), fit.replicates(), settings, p.group)
    return group, laws, fit.points()


def _mix(cfg: DictConfig, scenarios: list[str]) -> tuple[pd.DataFrame | None, dict]:
    """Hours per cluster and action type of the train pool (None: no composition) and their descriptions."""
    from e2e_scale.laws.plan import cluster_mix
    from e2e_scale.laws.plan_output import describe_clusters

    p = cfg.plan_data
    if p.clusters_csv:
        mix = pd.read_csv(p.clusters_csv)
        missing = [c for c in ("cluster", "hours", *scenarios) if c not in mix.columns]
        if missing:
            raise UserError(f"plan_data.clusters_csv={p.clusters_csv}: missing column(s) {missing}")
        return mix, describe_clusters(pd.DataFrame(), mix)
    if not _study_mix(cfg):
        return None, {}
    overrides = task_overrides()
    split = registry.read("split", cfg, overrides)
    sessions = split.sessions()
    train = sessions.loc[sessions["split"] == "train", "session_id"].tolist()
    labels = registry.read("label", cfg, overrides).labels(train)
    mix = cluster_mix(labels, sessions, scenarios)
    return mix, describe_clusters(split.clusters(), mix)


def _json_hours(v: object) -> float | str | None:
    """Hours for the manifest: rounded, 'infeasible' where the clusters' capacity falls short."""
    if v is None:
        return None
    h = float(v)  # type: ignore[arg-type]
    return "infeasible" if h == float("inf") else round(h, 1)


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    from e2e_scale.config import to_container
    from e2e_scale.laws.plan import laws_table, parse_target, plan
    from e2e_scale.laws.plan_output import current_hours, plan_figure, plan_markdown
    from e2e_scale.laws.tables import csv_ready

    p = cfg.plan_data
    given = to_container(p.targets) or {}
    # null: an action type not planned
    targets = {str(k): parse_target(str(k), v) for k, v in given.items() if v is not None}
    if p.on_unreachable not in ("error", "note"):
        raise UserError(f"plan_data.on_unreachable={p.on_unreachable}: choose error or note")
    group, laws, points = _laws(cfg)
    if p.current_hours is not None:
        x0 = float(p.current_hours)
    elif p.laws_csv and "current_hours" in points.columns:
        x0 = float(points["current_hours"].dropna().max())
    elif p.laws_csv:
        raise UserError(
            "plan_data.laws_csv: give plan_data.current_hours (the hours the laws were fitted up to)"
        )
    else:
        x0 = current_hours(points, group)
    mix, describe = _mix(cfg, [s for s in laws if s != "all"])
    level = float(cfg.fit_laws.bootstrap.level)
    capacity = None if p.capacity is None else float(p.capacity)
    check, verdict, assumption = _plan_check(cfg, laws, out)
    if verdict is not None and not verdict.holds and mix is not None:
        log.warning("plan-data: %s", verdict.line)
        mix = None  # the fallback: the natural-mix plan alone
    result = plan(laws, targets, mix, x0, capacity, level, str(p.on_unreachable), "m", describe)
    result.targets.assign(group=group, current_hours=x0).pipe(csv_ready).to_csv(out / PLAN_CSV, index=False)
    csv_ready(result.gains).to_csv(out / GAINS_CSV, index=False)
    laws_table(laws, group).assign(current_hours=x0).to_csv(out / LAWS_CSV, index=False)
    n_rep = min((law.replicates.shape[0] for law in laws.values()), default=0)
    md = plan_markdown(result, group, x0, n_rep, level, mix is not None, assumption)
    (out / PLAN_MD).write_text(md)
    figure = plan_figure(laws, result, mix, x0, capacity, out / FIGURE) if p.figure else None
    for line in result.lines:
        log.info("plan-data: %s", line)
    c = result.combined
    summary: dict[str, Any] = {
        "group": group,
        "current_hours": x0,
        "targets": {k: f"{v:+.1%}" for k, v in targets.items()},
        "natural_hours": _json_hours(c.get("natural_hours")),
        "curated_hours": _json_hours(c.get("curated_hours")),
        "lines": result.lines,
        "assumption": "untested" if verdict is None else _state(verdict),
        "assumption_text": assumption,
        "fallback": verdict is not None and not verdict.holds,
        "figure": None if figure is None else FIGURE,
        **({"check": check} if check else {}),
    }
    return BuildResult(counts={"targets": len(targets), "replicates": n_rep}, summary=summary)


def _state(v: Verdict) -> str:
    return "held" if v.holds else {"own_hours": "missed", "total_hours": "failed"}.get(v.follows, "undecided")


def _plan_check(cfg: DictConfig, laws: dict[str, Law], out: Path) -> tuple[dict, Verdict | None, str]:
    """The held-out test's measurements, its verdict (None: not measured) and the assumption's text."""
    from e2e_scale.laws.curate import Measured, curated_name, rung_predictions, verdict
    from e2e_scale.laws.plan_output import UNTESTED

    if not cfg.pipeline.plan_check:
        return {}, None, UNTESTED
    rung, scenario = check_rung(cfg)
    name = curated_name(rung, scenario)
    overrides = task_overrides()
    runs = check_runs(cfg, overrides)
    if scenario not in laws:
        return {}, None, f"{UNTESTED} (plan_data.check: no law of {scenario} was fitted to test it.)"
    ladder = registry.artifact_for("make-splits", runs[0].cfg, runs[0].overrides)
    if not ladder.complete:
        return {}, None, f"{UNTESTED} (pipeline.plan_check: the curated rung {name} is not built yet)"
    info = registry.reader_of(ladder).curated()[name]
    split, metric = str(cfg.fit_laws.split), str(cfg.fit_laws.metric)
    rows, missing = [], []
    for r in runs:
        art = registry.artifact_for("evaluate", r.cfg, r.overrides)
        if not art.complete:
            missing.append(art.build_command)
            continue
        m = registry.reader_of(art).metrics()
        row = m[(m["split"] == split) & (m["metric"] == metric) & (m["scenario"] == scenario)]
        if row.empty:
            missing.append(f"{r.rung} s{r.seed}: no {split} {metric} of {scenario}")
            continue
        first = row.iloc[0]
        kind = "curated" if r.rung == name else "natural"
        rows.append(
            {
                "rung": r.rung,
                "kind": kind,
                "seed": r.seed,
                "value": first["value"],
                "lo": first.get("lo"),
                "hi": first.get("hi"),
                "n": first.get("n"),
            }
        )
    table = pd.DataFrame(rows, columns=["rung", "kind", "seed", "value", "lo", "hi", "n"])
    law, share = laws[scenario], float(info["pool_action_share"])
    predicted = {
        "curated": rung_predictions(law, info["hours"], info["action_hours"], share),
        "natural": rung_predictions(law, info["natural_hours"], info["natural_action_hours"], share),
    }
    table.assign(
        own_hours=table["kind"].map(lambda k: predicted[k]["own_hours"]),
        total_hours=table["kind"].map(lambda k: predicted[k]["total_hours"]),
    ).to_csv(out / CHECK_CSV, index=False)
    check: dict[str, Any] = {
        "rung": rung,
        "scenario": scenario,
        "curated_rung": name,
        "split": split,
        "metric": metric,
        "rung_info": info,
        "predicted": predicted,
        "missing": missing,
    }
    cur = table[table["kind"] == "curated"]
    if cur.empty:
        text = (
            f"{UNTESTED} (pipeline.plan_check: the curated rung {name} is not evaluated yet: "
            f"{missing[0] if missing else 'no evaluation'})"
        )
        return check, None, text
    measured = {}
    for kind, part in table.groupby("kind"):
        mm = Measured(*(part[c].to_numpy(float) for c in ("value", "lo", "hi")))
        measured[kind] = {
            "seeds": part["seed"].tolist(),
            "values": part["value"].round(4).tolist(),
            "mean": round(mm.mean, 4),
            "interval": [round(x, 4) for x in mm.interval()],
        }
    v = verdict(
        scenario,
        rung,
        predicted["curated"],
        Measured(*(cur[c].to_numpy(float) for c in ("value", "lo", "hi"))),
    )
    line = v.line
    if "natural" in measured:  # the law's own error on the natural rung, and the contrast of the two rungs
        nat = measured["natural"]["mean"]
        law_nat = predicted["natural"]["own_hours"]
        check["ratio"] = {
            "measured": round(float(cur["value"].mean()) / nat, 4),
            "own_hours": round(predicted["curated"]["own_hours"] / predicted["natural"]["own_hours"], 4),
            "total_hours": round(
                predicted["curated"]["total_hours"] / predicted["natural"]["total_hours"], 4
            ),
        }
        line += (
            f" On the natural rung {rung} it measured {nat:.3g} m, the law {law_nat:.3g} m; "
            f"curated / natural: measured {check['ratio']['measured']:.3f}, own hours "
            f"{check['ratio']['own_hours']:.3f}, total hours {check['ratio']['total_hours']:.3f}."
        )
    check.update(
        measured=measured,
        follows=v.follows,
        within=v.within,
        holds=v.holds,
        prediction_error=round(v.prediction_error, 4),
    )
    return check, v, line


class PlanDataReader(Reader):
    """The data-collection plan: per-target hours, per-action gains, the laws used, plan.md, the figure."""

    def table(self) -> pd.DataFrame:
        return pd.read_csv(self.path / PLAN_CSV)

    def gains(self) -> pd.DataFrame:
        try:
            return pd.read_csv(self.path / GAINS_CSV)
        except pd.errors.EmptyDataError:
            return pd.DataFrame()

    def laws(self) -> pd.DataFrame:
        """The laws planned with, in the format ``plan_data.laws_csv`` reads (replicates included)."""
        return pd.read_csv(self.path / LAWS_CSV)

    def markdown(self) -> str:
        return (self.path / PLAN_MD).read_text()

    def check(self) -> pd.DataFrame:
        """The held-out test's measurements (rung, kind, seed, value, lo, hi, n, both models' predictions);
        empty where pipeline.plan_check was off."""
        path = self.path / CHECK_CSV
        return pd.read_csv(path) if path.is_file() else pd.DataFrame()

    def figure(self) -> Path | None:
        path = self.path / FIGURE
        return path if path.is_file() else None


class PlanData(Stage):
    name = "plan-data"
    help = "hours to drive for per-action FDE targets: natural mix against curated clusters"
    inputs = (
        Input("fit-laws", when=_study_laws),
        Input("split", when=_study_mix),
        Input("label", when=_study_mix),
    )
    schema_version = 2  # 2: the held-out test's verdict from which model the measured interval holds
    volatile = True  # keyed by fit-laws, which is keyed by which evaluate runs exist
    optional = True
    reader = PlanDataReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        subset = section(cfg.plan_data)
        subset.pop("check", None)  # without the check: the key the plan alone always had
        if cfg.pipeline.plan_check:  # the test's settings and which of its evaluations exist
            runs = check_runs(cfg, task_overrides())
            arts = [registry.artifact_for("evaluate", r.cfg, r.overrides) for r in runs]
            subset["check"] = {
                **section(cfg.plan_data.check),
                "evaluations": [a.key for a in arts if a.complete],
            }
        for key in ("laws_csv", "clusters_csv"):
            if subset.get(key):
                subset[key] = _sha1(subset[key])
        subset["bootstrap"] = section(cfg.fit_laws.bootstrap)
        name = Path(cfg.plan_data.laws_csv).stem if cfg.plan_data.laws_csv else f"{cfg.run_name}-plan"
        return name, subset

    def enabled(self, cfg: DictConfig) -> bool:
        return bool(cfg.pipeline.plan_data)

    def check_runs(self, cfg: DictConfig, overrides: Sequence[str] = ()) -> list[RunSpec]:
        """The runs ``pipeline.plan_check`` trains and evaluates before this stage (:func:`check_runs`)."""
        return check_runs(cfg, overrides)

    def run(self, cfg: DictConfig) -> Path:
        path = run_stage(cfg, self.name, build).path
        log.info("plan-data: %s", path / PLAN_MD)
        return path


STAGE = PlanData()
