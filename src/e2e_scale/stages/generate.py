"""`e2e-scale generate`: the synthetic driving world, written in the log format (docs/data-format.md)."""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
import pyarrow.parquet as pq
from omegaconf import DictConfig

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.logs import framestore, io, schema
from e2e_scale.stages._shards import Plan, Units, build_whole, run_sharded
from e2e_scale.stages.contract import LogFolderReader, Stage, section
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import Artifact, BuildResult

if TYPE_CHECKING:
    from e2e_scale.world.synth import RegionResult, RegionTask

log = logging.getLogger(__name__)

#: the ego states' part files of the tasks, in the build folder until ``ego_states.parquet`` is written
EGO_PARTS = ".ego-parts"
#: hours of driving one task holds at most (its ego states, ~45 MB per hour): memory does not grow with
#: the world; a region's map is built once per task, so not much smaller
TASK_HOURS = 10.0


def _check_config(cfg: DictConfig) -> None:
    from e2e_scale.world.geography import REGIONS

    w = cfg.world
    if not 1 <= w.regions <= len(REGIONS):
        raise UserError(f"world.regions={w.regions}: the catalogue has 1 to {len(REGIONS)} regions")
    if w.hours <= 0 or not 0 < w.session_min_minutes <= w.session_max_minutes:
        raise UserError(
            "world.hours must be > 0 and 0 < world.session_min_minutes <= world.session_max_minutes"
        )
    for name in ("road_type_mix", "daylight_mix", "surface_mix"):
        allowed = {
            "road_type_mix": schema.ROAD_TYPES,
            "daylight_mix": schema.DAYLIGHT_CLASSES,
            "surface_mix": schema.ROAD_SURFACES,
        }[name]
        mix = dict(w[name])
        unknown = set(mix) - set(allowed)
        if unknown or any(v < 0 for v in mix.values()) or sum(mix.values()) <= 0:
            raise UserError(f"world.{name}: shares must be >= 0 over {list(allowed)} (got {mix})")
    unknown_cams = set(cfg.camera.names) - set(schema.CAMERAS)
    if unknown_cams or not cfg.camera.names:
        raise UserError(f"camera.names: choose from {list(schema.CAMERAS)} (got {list(cfg.camera.names)})")
    if cfg.camera.stride < 1:
        raise UserError("camera.stride must be >= 1 (keep every n-th ego state as a frame)")


def recovery_clips(cfg: DictConfig, plans: list) -> list | None:
    """The recovery clips' plans and perturbations (``generate.recovery``), or None when off."""
    from e2e_scale.world.replay import recovery_clips as clips

    return clips(cfg, plans)


def recovery_summary(sessions: pd.DataFrame, frames: pd.DataFrame) -> dict:
    """How much of the world is recovery clips: sessions, hours and frame states."""
    rec = sessions.loc[sessions["recovery"].astype(bool), "session_id"]
    states = frames.drop_duplicates(["session_id", "state_index"])
    n_rec = int(states["session_id"].isin(rec).sum())
    return {
        "clips": len(rec),
        "hours": float(sessions.loc[sessions["recovery"].astype(bool), "duration_s"].sum() / 3600),
        "frame_states": n_rec,
        "share_of_frame_states": n_rec / max(len(states), 1),
    }


def plan(cfg: DictConfig, artifact: Artifact) -> Plan:
    """The world's sessions as units, region by region in plan order: the same in every job.

    A task drives a run of one region's sessions on one map and scene; a session's weight is its length.
    """
    from e2e_scale.world.replay import plan_world, region_task

    _check_config(cfg)
    world = plan_world(cfg)
    plans, hubs, cameras, recovery = world.plans, world.hubs, world.cameras, world.recovery
    ordered = [p for r in sorted({p.region_index for p in plans}) for p in plans if p.region_index == r]

    log.info(
        "world of %.2f h in %d sessions over %d regions",
        sum(p.duration_s for p in plans) / 3600,
        len(plans),
        len({p.region_index for p in plans}),
    )
    return Plan(
        units=Units(
            weights=[p.duration_s for p in ordered],
            keys=[p.region_index for p in ordered],
            sizes=[1] * len(ordered),
        ),
        tasks=lambda spans, out: [
            region_task(cfg, world, ordered[s.start].region_index, [ordered[i] for i in s], out)
            for s in spans
        ],
        work=generate_spilled,
        finish=lambda results, out: write_world(cfg, out, by_region(results), cameras, hubs, recovery),
        workers=int(cfg.generate.workers),
        desc="generate sessions",
        max_task_weight=TASK_HOURS * 3600.0,
    )


def _ego_part(out: Path, session_id: str) -> Path:
    return out / EGO_PARTS / f"{session_id}.parquet"


def generate_spilled(task: RegionTask) -> RegionResult:
    """:func:`generate_region`, its ego states written to a part file under the task's folder instead of
    returned: the parent never holds the world's states, whatever its hours."""
    from e2e_scale.world.synth import generate_region

    r = generate_region(task)
    if len(r.ego_states):
        io.write_table(
            r.ego_states, _ego_part(task.out_dir, r.sessions["session_id"].iloc[0]), schema.EGO_STATES
        )
    return replace(r, ego_states=r.ego_states.iloc[:0])


def write_ego_parts(out: Path, session_ids: Sequence[str]) -> None:
    """``ego_states.parquet`` from the tasks' part files, streamed in session order (then removed)."""
    parts = [p for p in (_ego_part(out, sid) for sid in session_ids) if p.is_file()]
    writer = None
    try:
        for path in parts:
            table = pq.read_table(path)
            if writer is None:
                writer = pq.ParquetWriter(out / "ego_states.parquet", table.schema)
            writer.write_table(table.cast(writer.schema))
    finally:
        if writer is not None:
            writer.close()
    if writer is None:  # no state at all: the empty table with the contract's columns
        io.write_table(
            pd.DataFrame({c: [] for c in schema.EGO_STATES.names}),
            out / "ego_states.parquet",
            schema.EGO_STATES,
        )
    shutil.rmtree(out / EGO_PARTS, ignore_errors=True)


def _concat(parts: list[pd.DataFrame]) -> pd.DataFrame:
    kept = [d for d in parts if len(d)]
    return pd.concat(kept, ignore_index=True) if kept else parts[0]


def by_region(results: list[RegionResult]) -> list[RegionResult]:
    """One result per region from the results of runs of its sessions, in order (one map row each)."""
    groups: list[list[RegionResult]] = []
    for r in results:
        if groups and groups[-1][0].region_index == r.region_index:
            groups[-1].append(r)
        else:
            groups.append([r])
    merged = []
    for g in groups:
        if len(g) == 1:
            merged.append(g[0])
            continue
        merged.append(
            replace(
                g[0],
                sessions=_concat([r.sessions for r in g]),
                ego_states=_concat([r.ego_states for r in g]),
                frames=_concat([r.frames for r in g]),
                maneuvers=_concat([r.maneuvers for r in g]),
                sheet=[img for r in g for img in r.sheet],
                plot_sessions=[path for r in g for path in r.plot_sessions],
            )
        )
    return merged


def write_world(
    cfg: DictConfig,
    out: Path,
    results: list[RegionResult],
    cameras: list,
    hubs: Sequence[int],
    recovery: list | None,
) -> BuildResult:
    """The log folder's tables, figures and summary from one result per region, in region order."""
    from e2e_scale.world.figures import contact_sheet, region_maps
    from e2e_scale.world.geography import REGIONS
    from e2e_scale.world.summary import world_summary_chunked

    w = cfg.world
    sessions = pd.concat([r.sessions for r in results], ignore_index=True)
    frames = pd.concat([r.frames for r in results], ignore_index=True)
    maneuvers = pd.concat([r.maneuvers for r in results], ignore_index=True)
    io.write_table(sessions, out / "sessions.parquet", schema.SESSIONS)
    write_ego_parts(out, list(sessions["session_id"]))
    io.write_table(frames, out / "frames.parquet", schema.FRAMES)
    framestore.write_shard_index(out, frames)
    io.write_table(
        pd.DataFrame([asdict(c) for c in cameras]).rename(columns={"name": "camera"}),
        out / "cameras.parquet",
        schema.CAMERAS_TABLE,
    )
    io.write_table(pd.DataFrame([r.map_row for r in results]), out / "maps.parquet", schema.MAPS)
    io.write_table(
        pd.concat([r.lane_attributes for r in results], ignore_index=True),
        out / io.LANE_ATTRIBUTES_FILE,
        schema.LANE_ATTRIBUTES,
    )
    if len(maneuvers):
        io.write_table(maneuvers, out / io.GROUND_TRUTH_DIR / "maneuvers.parquet", schema.MANEUVERS)
    else:
        (out / io.GROUND_TRUTH_DIR).mkdir(exist_ok=True)
        pd.DataFrame({c: [] for c in schema.MANEUVERS.names}).to_parquet(
            out / io.GROUND_TRUTH_DIR / "maneuvers.parquet"
        )
    contact_sheet([img for r in results for img in r.sheet], out / "contact_sheet.png")
    region_maps(
        [(REGIONS[r.region_index].name, r.plot_lanes, r.plot_sessions) for r in results], out / "regions.png"
    )
    ego_columns = ["session_id", "timestamp_s", "lat", "lon", "road_type"]
    summary = world_summary_chunked(
        sessions,
        io.session_chunks(out, "ego_states.parquet", ego_columns),
        len(frames),
        maneuvers,
        w.state_rate_hz,
    )
    summary["hub_regions"] = [REGIONS[h].name for h in hubs]
    if recovery is not None:
        summary["recovery"] = recovery_summary(sessions, frames)
    summary["targets"] = {
        "road_type_mix": dict(w.road_type_mix),
        "daylight_mix": dict(w.daylight_mix),
        "surface_mix": dict(w.surface_mix),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    counts = {
        "sessions": len(sessions),
        "ego_states": summary["ego_states"],
        "frames": len(frames),
        "maps": len(results),
        "maneuvers": len(maneuvers),
    }
    return BuildResult(counts=counts, summary=summary)


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    """The whole world in this process (``generate.workers`` processes): what ``run`` does unsharded."""
    return build_whole(plan(cfg, artifact), out)


class GenerateReader(LogFolderReader):
    """The synthetic world: a log folder in the log format (docs/data-format.md) plus its ground truth."""


class Generate(Stage):
    name = "generate"
    help = "synthesise the default data source: maps, 10 Hz sessions, ODD tags, camera frames"
    reader = GenerateReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        subset = {"world": to_container(cfg.world), "camera": to_container(cfg.camera)}
        gen = section(cfg.generate)
        if gen.get("recovery"):  # recovery clips change the world; without them the key stays what it was
            subset["recovery"] = {k: v for k, v in gen.items() if k.startswith("recovery")}
        frames = framestore.key_of(cfg.frames.layout, cfg.frames.shard_mb)
        if frames is not None:  # sharded frames; the default layout keeps the keys it had
            subset["frames"] = frames
        return cfg.run_name, subset

    def enabled(self, cfg: DictConfig) -> bool:
        return not cfg.source  # real logs replace the synthetic world

    def check(self, cfg: DictConfig) -> None:
        _check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        """Generate the world (or one part of it with ``shard=``, or merge its parts with ``shards=``)."""
        path = run_sharded(cfg, "generate", plan)
        if cfg.shard is not None:
            return path  # one part of a sharded world: the merge writes the tables and the summary
        summary = GenerateReader(artifact_for("generate", cfg)).summary
        log.info(
            "world: %.2f h, %d sessions, %d frames, %d regions in %d countries -> %s",
            summary["hours"],
            summary["sessions"],
            summary["frames"],
            summary["regions"],
            summary["countries"],
            path,
        )
        log.info(
            "road types %s | daylight %s | surface %s | actions %s",
            summary["road_type_mix"],
            summary["daylight_mix"],
            summary["surface_mix"],
            summary["action_mix"],
        )
        return path


STAGE = Generate()
