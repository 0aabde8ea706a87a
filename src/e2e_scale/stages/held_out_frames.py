"""`e2e-scale held-out-frames`: the val and test sessions of the synthetic world rendered densely.

Evaluation is cheap and its intervals are wide on the few frames generate renders (every `camera.stride`-th
state, the training rate), so the held-out sessions are rendered again at `held_out_frames.stride`: a frame
every 0.5 s on the demo instead of 5 s. The split decides which sessions are held out only after generate
(geofencing needs the whole log), so this stage comes after split: it re-drives those sessions from the
world's config (``world.replay``; each drive is checked against the logged ego states), renders them with
generate's renderer through the frame store, and writes their ``frames.parquet``. ``evaluate`` builds its
val/test samples from these frames (label labels every 10 Hz state); training samples never see them.
Imported or real logs have no world to render: the stage is off there (``source=``) and evaluate uses the
log's own frames, as it does with ``held_out_frames.stride=null``.
"""

from __future__ import annotations

import logging
import resource
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.logs import io, schema
from e2e_scale.stages import registry
from e2e_scale.stages._runner import run_stage, task_overrides
from e2e_scale.stages._shards import run_tasks
from e2e_scale.stages.contract import Input, Reader, Stage
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

FRAMES = "frames.parquet"


def check_config(cfg: DictConfig) -> None:
    """One line for a setting the stage cannot run with."""
    h = cfg.held_out_frames
    if h.stride is not None and int(h.stride) < 1:
        raise UserError(f"held_out_frames.stride={h.stride}: must be >= 1 [states], or null to switch it off")
    unknown = [s for s in h.splits if s not in ("val", "test")]
    if unknown or not h.splits:
        raise UserError(f"held_out_frames.splits={list(h.splits)}: choose from val, test")


def cpu_seconds() -> float:
    """CPU time of this process and its finished children [s] (what a stage's build costs on any load)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    from e2e_scale.world import replay

    check_config(cfg)
    cpu0 = cpu_seconds()
    h = cfg.held_out_frames
    overrides = task_overrides()
    split = registry.read("split", cfg, overrides).sessions()
    source = registry.read("validate", cfg, overrides).usable_source()
    held = split[split["split"].isin(list(h.splits))]
    ids = held["session_id"].tolist()
    ego = io.read_table(
        source, "ego_states.parquet", columns=["session_id", "state_index", "x", "y"], sessions=ids
    )
    tasks = replay.replay_tasks(cfg, ids, ego, out, int(h.stride))
    sizes = [len(t.task.sessions) for t in tasks]
    weights = [sum(p.duration_s for p in t.task.sessions) for t in tasks]
    parts = run_tasks(replay.render_sessions, tasks, sizes, weights, int(h.workers), "render held-out")
    kept = [p for p in parts if len(p)]
    frames = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame(columns=schema.FRAMES.names)
    io.write_table(frames, out / FRAMES, schema.FRAMES)
    logged = io.read_table(source, FRAMES, sessions=ids)
    per_split = {}
    for name in h.splits:
        sids = set(held.loc[held["split"] == name, "session_id"])
        mine = frames[frames["session_id"].isin(sids)].drop_duplicates(["session_id", "state_index"])
        theirs = logged[logged["session_id"].isin(sids)].drop_duplicates(["session_id", "state_index"])
        per_split[name] = {
            "sessions": len(sids),
            "clusters": int(held.loc[held["split"] == name, "cluster"].nunique()),
            "frame_states": len(mine),
            "log_frame_states": len(theirs),
        }
    rate = float(cfg.world.state_rate_hz)
    summary = {
        "stride": int(h.stride),
        "frame_every_s": int(h.stride) / rate,
        "log_frame_every_s": int(cfg.camera.stride) / rate,
        "cameras": list(cfg.camera.names),
        "splits": per_split,
        "cpu_s": round(cpu_seconds() - cpu0, 1),
    }
    log.info(
        "held-out frames every %.2f s (the log's: %.2f s): %s",
        summary["frame_every_s"],
        summary["log_frame_every_s"],
        ", ".join(
            f"{k} {v['frame_states']} states ({v['log_frame_states']} in the log)"
            for k, v in per_split.items()
        ),
    )
    counts = {f"{k}_frame_states": v["frame_states"] for k, v in per_split.items()}
    return BuildResult(counts={"frames": len(frames), **counts}, summary=summary)


class HeldOutFramesReader(Reader):
    """The held-out sessions' dense frames: their ``frames.parquet`` rows and a reader of their JPEGs."""

    @property
    def splits(self) -> list[str]:
        """The splits whose sessions were rendered densely."""
        return list(self.summary["splits"])

    def frames(self) -> pd.DataFrame:
        """session_id, state_index, camera, path (relative to this artifact), as a log's frames.parquet."""
        return io.read_table(self.path, FRAMES)

    def open_frames(self, cfg: DictConfig, frames: pd.DataFrame, keys: pd.DataFrame) -> Any:
        """The model's inputs for samples ``keys`` (decoded and resized as train's JPEG source does)."""
        from e2e_scale.training import frames as frame_io
        from e2e_scale.training.inputs import train_image_size

        size = train_image_size(cfg) or (int(cfg.camera.width), int(cfg.camera.height))
        views = list(cfg.cameras.views)
        return frame_io.JpegFrames(self.path, frame_io.frame_paths(frames, keys, views), tuple(size))


def applies(cfg: DictConfig) -> bool:
    """Whether the study renders its held-out sessions densely: a synthetic world with a stride set."""
    return not cfg.source and cfg.held_out_frames.stride is not None


class HeldOutFrames(Stage):
    name = "held-out-frames"
    help = "render the val/test sessions of the synthetic world densely (a frame every 0.5-1 s) for evaluate"
    inputs = (Input("generate"), Input("split"))
    reader = HeldOutFramesReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        h = cfg.held_out_frames
        return cfg.run_name, {"stride": h.stride, "splits": sorted(h.splits)}

    def enabled(self, cfg: DictConfig) -> bool:
        return applies(cfg)

    def upstream(self, cfg: DictConfig) -> list[str]:
        return super().upstream(cfg) if applies(cfg) else []

    def check(self, cfg: DictConfig) -> None:
        check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        check_config(cfg)
        if not applies(cfg):
            raise UserError(
                "held-out-frames renders the synthetic world's held-out sessions: it does not apply with "
                "source= (real logs) or held_out_frames.stride=null; evaluate uses the log's own frames there"
            )
        path = run_stage(cfg, self.name, build)
        log.info("held-out-frames: %s", path)
        return path


STAGE = HeldOutFrames()
