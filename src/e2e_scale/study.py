"""A finished study, loaded through the artifact store: compose a config, find every artifact, read tables.

Pure and importable (the report stage, the notebook and tests use it): nothing here builds anything. Every
artifact is found from the composed config with :func:`e2e_scale.stages.registry.artifact_for`, in the
order the stages' inputs give (:mod:`e2e_scale.stages.dag`) over the study's grid
(:func:`e2e_scale.stages.grid.study_grid`), and read through its stage's reader, never from a typed path
or "the newest folder", so a notebook sees exactly what the stages of the same overrides wrote::

    from e2e_scale import study
    s = study.load(["profile=demo"])
    s.metrics()          # long table: hours, value, metric, scenario, backbone, cameras, seed, split, ...
    s.mdbf()             # closed-loop MDBF per run and scenario with its Poisson interval
    s.fit_tables()       # fit-laws' tables (table2, extrapolation, ...) as DataFrames
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from e2e_scale.config import CONFIG_DIR
from e2e_scale.errors import MissingArtifactError, UserError
from e2e_scale.laws.data import split_group  # noqa: F401  (the study API's name for it)
from e2e_scale.stages import registry
from e2e_scale.stages.contract import RUN, STUDY
from e2e_scale.store import Artifact

#: columns of the open-loop long table (fit-laws' input format) and of the MDBF table
METRIC_COLUMNS = ("hours", "value", "metric", "scenario", "backbone", "cameras", "seed", "split")
MDBF_COLUMNS = (
    "hours",
    "rung",
    "backbone",
    "cameras",
    "seed",
    "scenario",
    "distance_km",
    "failures",
    "estimate",
    "lower",
    "upper",
    "confidence",
    "run",
)


def compose(overrides: Sequence[str] = (), config_name: str = "report") -> DictConfig:
    """The config a stage sees for these command-line overrides (Hydra's compose API over configs/; every
    stage's primary config is offered once the registry has loaded them)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    registry.stages()
    try:
        if GlobalHydra.instance().is_initialized():  # inside a stage: Hydra already searches configs/
            return hydra_compose(config_name, overrides=list(overrides))
        with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
            return hydra_compose(config_name, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UserError(f"config {config_name} with {list(overrides)}: {first}") from None


def profile_name(cfg: DictConfig, overrides: Sequence[str] = ()) -> str:
    """The ``profile=`` option the config was composed with (Hydra's choice, the overrides, the default)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        return str(HydraConfig.get().runtime.choices["profile"])
    except (ValueError, KeyError):
        pass
    for o in reversed(list(overrides)):
        if o.startswith("profile="):
            return o.split("=", 1)[1]
    for entry in OmegaConf.load(CONFIG_DIR / "common.yaml").get("defaults", []):
        if isinstance(entry, Mapping) and "profile" in entry:
            return str(entry["profile"])
    return str(cfg.run_name)


@dataclass(frozen=True)
class Run:
    """One rung x backbone x camera set x seed of the grid and the artifacts its stages write."""

    rung: str
    hours: float
    backbone: str
    cameras: str
    seed: int
    overrides: tuple[str, ...]
    #: every run-scope stage's artifact of this run, by stage (None where it cannot be keyed, e.g. an
    #: unknown simulator: the open-loop study stands without it)
    artifacts: Mapping[str, Artifact | None]

    @property
    def label(self) -> str:
        return f"{self.rung} {self.backbone} {self.cameras} s{self.seed}"

    @property
    def train(self) -> Artifact:
        return self.artifacts["train"]  # type: ignore[return-value]

    @property
    def evaluate(self) -> Artifact:
        return self.artifacts["evaluate"]  # type: ignore[return-value]

    @property
    def closed_loop(self) -> Artifact | None:
        return self.artifacts.get("closed-loop")


@dataclass
class Study:
    """Every artifact of one composed study config, found through the store (finished or not)."""

    cfg: DictConfig
    overrides: list[str]
    data: dict[str, Artifact]
    optional: dict[str, Artifact]
    runs: list[Run]
    frame_caches: list[Artifact]
    fit_laws: Artifact | None
    fit_laws_error: str | None = None
    notes: list[str] = field(default_factory=list)

    # ---- what exists ---------------------------------------------------------------------------------------
    @property
    def source(self) -> str | None:
        """``source=`` (the user's log folder) or None for the synthetic world."""
        return str(Path(self.cfg.source).resolve()) if self.cfg.source else None

    def evaluated(self) -> list[Run]:
        return [r for r in self.runs if r.evaluate.complete]

    def driven(self) -> list[Run]:
        return [r for r in self.runs if r.closed_loop is not None and r.closed_loop.complete]

    def missing_required(self) -> list[tuple[str, str]]:
        """(stage, build command) of every required input that is not finished: data stages, fit-laws."""
        out = [(stage, a.build_command) for stage, a in self.data.items() if not a.complete]
        if self.fit_laws is None:
            out.append(("fit-laws", self._fit_laws_command()))
        elif not self.fit_laws.complete:
            out.append(("fit-laws", self.fit_laws.build_command))
        return out

    def _fit_laws_command(self) -> str:
        return registry.build_command("fit-laws", self.overrides)

    def require(self, stage: str = "report") -> None:
        """A one-line MissingArtifactError naming the command that builds the first missing required input."""
        missing = self.missing_required()
        if not missing:
            return
        name, command = missing[0]
        build_command = registry.build_command
        why = f" ({self.fit_laws_error.split(';')[0]})" if name == "fit-laws" and self.fit_laws_error else ""
        raise MissingArtifactError(
            f"{stage} needs a finished '{name}' artifact for this config{why}; build it with: {command} "
            f"(or the whole study: {build_command('pipeline', self.overrides)})"
        )

    def artifacts(self, complete_only: bool = True) -> list[Artifact]:
        """Every artifact of the study, data stages first, then the grid's runs, then fit-laws."""
        arts: list[Artifact] = [*self.data.values(), *self.optional.values(), *self.frame_caches]
        run_stages = list(dict.fromkeys(stage for r in self.runs for stage in r.artifacts))
        for stage in run_stages:  # stage by stage, as the report lists them
            arts += [r.artifacts[stage] for r in self.runs if r.artifacts.get(stage) is not None]
        if self.fit_laws is not None:
            arts.append(self.fit_laws)
        return [a for a in arts if a.complete] if complete_only else arts

    def keys(self) -> list[tuple[str, str, str]]:
        """(stage, name, key) of every finished artifact: what a report of this study is keyed by."""
        return sorted({(a.stage, a.name, a.key) for a in self.artifacts()})

    # ---- tables --------------------------------------------------------------------------------------------
    def metrics(self) -> pd.DataFrame:
        """Open-loop metrics of every evaluated run, fit-laws' long format plus ``n``, ``rung``, ``run``."""
        frames = []
        for r in self.evaluated():
            df = registry.reader_of(r.evaluate).metrics()
            frames.append(df.assign(rung=r.rung, run=r.evaluate.name))
        if not frames:
            return pd.DataFrame(columns=[*METRIC_COLUMNS, "n", "rung", "run"])
        return _sort(pd.concat(frames, ignore_index=True))

    def baseline(self) -> pd.DataFrame:
        """The constant-velocity baseline evaluate writes beside each run (``baseline`` in metrics.json),
        in the same long format; empty where no evaluate run has it."""
        from e2e_scale.training.metrics import long_rows

        rows = []
        for r in self.evaluated():
            doc = registry.reader_of(r.evaluate).document()
            if not doc.get("baseline"):
                continue
            meta = {"hours": float(doc["hours"]), "backbone": doc["backbone"], "cameras": doc["cameras"]}
            for row in long_rows(doc["baseline"], {**meta, "seed": doc["seed"]}):
                rows.append({**row, "rung": r.rung, "run": r.evaluate.name})
        if not rows:
            return pd.DataFrame(columns=[*METRIC_COLUMNS, "n", "rung", "run"])
        return _sort(pd.DataFrame(rows))

    def mdbf(self) -> pd.DataFrame:
        """Closed-loop MDBF per driven run and scenario: estimate (NaN: no failure), Poisson interval."""
        rows = []
        for r in self.driven():
            doc = registry.reader_of(r.closed_loop).document()
            for scenario, m in doc["scenarios"].items():
                rows.append(
                    {
                        "hours": float(doc["hours"]),
                        "rung": r.rung,
                        "backbone": doc["backbone"],
                        "cameras": int(doc["cameras"]),
                        "seed": int(doc["seed"]),
                        "scenario": scenario,
                        "distance_km": float(m["distance_km"]),
                        "failures": int(m["failures"]),
                        "estimate": np.nan if m["estimate"] is None else float(m["estimate"]),
                        "lower": float(m["lower"]),
                        "upper": np.nan if m["upper"] is None else float(m["upper"]),
                        "confidence": float(m["confidence"]),
                        "run": r.closed_loop.name,
                        "oracle_failures": int(doc.get("oracle", {}).get(scenario, {}).get("failures", 0)),
                    }
                )
        if not rows:
            return pd.DataFrame(columns=[*MDBF_COLUMNS, "oracle_failures"])
        return pd.DataFrame(rows).sort_values(["backbone", "cameras", "seed", "hours", "scenario"])

    def _fit_reader(self) -> Any:
        if self.fit_laws is None or not self.fit_laws.complete:
            return None
        return registry.reader_of(self.fit_laws)

    def fit_tables(self) -> dict[str, pd.DataFrame]:
        """fit-laws' tables by name (DataFrames); empty when fit-laws is not finished."""
        reader = self._fit_reader()
        return {} if reader is None else reader.tables()

    def fit_points(self) -> pd.DataFrame:
        """The long table fit-laws fitted (its ``points.csv``, or the CSV given with ``fit_laws.input``)."""
        reader = self._fit_reader()
        points = pd.DataFrame() if reader is None else reader.points()
        return points if not points.empty else pd.DataFrame(columns=list(METRIC_COLUMNS))

    def fit_summary(self) -> dict[str, Any]:
        reader = self._fit_reader()
        return {} if reader is None else reader.summary

    def readers(self) -> dict[str, Any]:
        """The reader of every finished study-scope artifact (data stages and optional ones), by stage."""
        return {
            stage: registry.reader_of(a) for stage, a in {**self.data, **self.optional}.items() if a.complete
        }

    def manifests(self) -> pd.DataFrame:
        """One row per finished artifact: stage, name, key, path, build seconds, when and where built."""
        rows = []
        for a in self.artifacts():
            m = a.manifest()
            host = m.get("host") or {}
            rows.append(
                {
                    "stage": a.stage,
                    "name": a.name,
                    "key": a.key,
                    "path": str(a.path),
                    "build_seconds": float(m.get("build_seconds", np.nan)),
                    "created_utc": m.get("created_utc"),
                    "hostname": host.get("hostname"),
                    "cpu": host.get("cpu"),
                    "cores": host.get("cores"),
                    "gpu": host.get("gpu"),
                }
            )
        return pd.DataFrame(
            rows,
            columns=[
                "stage",
                "name",
                "key",
                "path",
                "build_seconds",
                "created_utc",
                "hostname",
                "cpu",
                "cores",
                "gpu",
            ],
        )


def _sort(df: pd.DataFrame) -> pd.DataFrame:
    keys = [c for c in ("split", "metric", "scenario", "backbone", "cameras", "seed", "hours") if c in df]
    return df.sort_values(keys, kind="stable").reset_index(drop=True)


def find(cfg: DictConfig, overrides: Sequence[str] = ()) -> Study:
    """Every artifact of the study the config describes, finished or not (nothing is read or built).

    The stages and their order come from the declared inputs: study-scope stages before the grid are the
    data stages (optional ones, e.g. plan, are reported when missing, not required), run-scope stages are
    resolved for every run of the grid, and the volatile stages (fit-laws, the report) come last.
    """
    with registry.batch():
        return _find(cfg, list(overrides))


def _find(cfg: DictConfig, overrides: list[str]) -> Study:
    from e2e_scale.stages.dag import study_order
    from e2e_scale.stages.grid import study_grid

    order = [s for s in study_order() if s.enabled(cfg)]
    data, optional = {}, {}
    for stage in order:
        if stage.scope == STUDY and not stage.volatile:
            (optional if stage.optional else data)[stage.name] = registry.artifact_for(
                stage.name, cfg, overrides
            )
    run_stages = [s for s in order if s.scope == RUN]
    runs, caches, notes = [], {}, []
    for spec in study_grid(cfg, overrides):
        arts: dict[str, Artifact | None] = {}
        for stage in run_stages:
            try:
                arts[stage.name] = registry.artifact_for(stage.name, spec.cfg, spec.overrides)
            except UserError as err:
                if not stage.optional:
                    raise
                arts[stage.name] = None
                notes.append(f"{stage.name} cannot be keyed: {err}")
        runs.append(Run(spec.rung, spec.hours, spec.backbone, spec.cameras, spec.seed, spec.overrides, arts))
        cache = registry.artifact_for("frame-cache", spec.cfg, spec.overrides)
        if cache.complete:
            caches[cache.path] = cache
    fit, fit_error = None, None
    try:
        fit = registry.artifact_for("fit-laws", cfg, overrides)
    except UserError as err:  # no evaluate run finished yet: fit-laws cannot even be keyed
        fit_error = str(err)
    for stage in order:  # optional steps after the laws (plan-data): keyed once fit-laws can be
        if stage.scope == STUDY and stage.volatile and stage.optional:
            try:
                optional[stage.name] = registry.artifact_for(stage.name, cfg, overrides)
            except UserError as err:
                notes.append(f"{stage.name} cannot be keyed: {err}")
    return Study(cfg, overrides, data, optional, runs, list(caches.values()), fit, fit_error, notes)


def load(overrides: Sequence[str] = (), config_name: str = "report") -> Study:
    """compose + find: the study of these command-line overrides (e.g. ``["profile=demo"]``)."""
    return find(compose(overrides, config_name), overrides)


# ---- fitted laws -------------------------------------------------------------------------------------------
def fitted_law(row: Mapping[str, Any], hours: Any) -> np.ndarray:
    """The law of one fit-laws table row (estimator and parameters; ``normaliser`` if the curve was divided
    by its maximum) evaluated at ``hours``, in the metric's own unit."""
    from e2e_scale.laws import estimators

    est = estimators.get(str(row["estimator"]))
    params = {k: float(row[k]) for k in est.param_names}
    scale = float(row.get("normaliser", 1.0) or 1.0)
    if any(math.isnan(v) for v in params.values()):
        return np.full(np.shape(np.atleast_1d(hours)), np.nan)
    return est.predict(est.theta(params), np.atleast_1d(np.asarray(hours, float))) * scale
