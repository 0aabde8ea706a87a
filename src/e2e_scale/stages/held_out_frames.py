"""`e2e-scale held-out-frames`: the val and test sessions of the synthetic world rendered densely.

Evaluation is cheap and its intervals are wide on the few frames generate renders (every `camera.stride`-th
state, the training rate), so the held-out sessions are rendered again at `held_out_frames.stride` (per
split; on the demo a test frame every 0.5 s and a val frame every 1 s instead of every 5 s). The split
decides which sessions are held out only after generate (geofencing needs the whole log), so this stage
comes after split: it re-drives those sessions from the world's config (``world.replay``; each drive is
checked against the logged ego states), renders them with generate's renderer through the frame store, and
writes their ``frames.parquet``. ``evaluate`` builds its val/test samples from these frames (label labels
every 10 Hz state); training samples never see them. Imported or real logs have no world to render: the
stage is off there (``source=``) and evaluate uses the log's own frames, as it does for a split whose
``held_out_frames.stride`` is null.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.logs import io, schema
from e2e_scale.stages import registry
from e2e_scale.stages._runner import cpu_seconds, run_stage, task_overrides
from e2e_scale.stages._shards import run_tasks
from e2e_scale.stages.contract import Input, Reader, Stage
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)

FRAMES = "frames.parquet"


def strides(cfg: DictConfig) -> dict[str, int]:
    """Every n-th state each held-out split is rendered at, for the splits rendered densely (null, or not
    denser than ``camera.stride``: none); one line for a setting the stage cannot run with."""
    given = dict(cfg.held_out_frames.stride or {})
    unknown = [s for s in given if s not in ("val", "test")]
    bad = {s: v for s, v in given.items() if v is not None and int(v) < 1}
    if unknown or bad:
        raise UserError(
            f"held_out_frames.stride={given}: splits val and test only, each >= 1 [states] or null "
            "(evaluate on the log's own frames)"
        )
    # a split is rendered only where that is denser than the log's own frames (the paper profile's log has
    # every state already)
    return {s: int(v) for s, v in sorted(given.items()) if v is not None and int(v) < int(cfg.camera.stride)}


def rendered_cameras(cfg: DictConfig) -> list[str]:
    """The rig's cameras some run of the study feeds its model: this config's camera set and every set of
    ``fit_laws.camera_sets`` (the grid's), in the rig's order; the others are not worth rendering."""
    from omegaconf import OmegaConf

    from e2e_scale.config import CONFIG_DIR

    wanted = set(cfg.cameras.views)
    for option in cfg.fit_laws.camera_sets or []:  # null: this config's camera set only
        path = CONFIG_DIR / "cameras" / f"{option}.yaml"
        if not path.is_file():
            raise UserError(f"fit_laws.camera_sets: unknown camera set '{option}' (configs/cameras/)")
        wanted |= set(OmegaConf.load(path).views)
    return [c for c in cfg.camera.names if c in wanted]


def build(cfg: DictConfig, artifact: Artifact, out: Path) -> BuildResult:
    from e2e_scale.world import replay

    every = strides(cfg)
    cpu0 = cpu_seconds()
    h = cfg.held_out_frames
    overrides = task_overrides()
    split = registry.read("split", cfg, overrides).sessions()
    source = registry.read("validate", cfg, overrides).usable_source()
    held = split[split["split"].isin(list(every))]
    ids = held["session_id"].tolist()
    ego = io.read_table(
        source, "ego_states.parquet", columns=["session_id", "state_index", "x", "y"], sessions=ids
    )
    cameras = rendered_cameras(cfg)
    by_session = dict(zip(held["session_id"], held["split"].map(every), strict=True))
    tasks = [replay.with_cameras(t, cameras) for t in replay.replay_tasks(cfg, by_session, ego, out)]
    sizes = [len(t.task.sessions) for t in tasks]
    weights = [sum(p.duration_s for p in t.task.sessions) for t in tasks]
    parts = run_tasks(replay.render_sessions, tasks, sizes, weights, int(h.workers), "render held-out")
    kept = [p for p in parts if len(p)]
    frames = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame(columns=schema.FRAMES.names)
    io.write_table(frames, out / FRAMES, schema.FRAMES)
    logged = io.read_table(source, FRAMES, sessions=ids)
    per_split = {}
    rate = float(cfg.world.state_rate_hz)
    for name in every:
        sids = set(held.loc[held["split"] == name, "session_id"])
        mine = frames[frames["session_id"].isin(sids)].drop_duplicates(["session_id", "state_index"])
        theirs = logged[logged["session_id"].isin(sids)].drop_duplicates(["session_id", "state_index"])
        per_split[name] = {
            "sessions": len(sids),
            "clusters": int(held.loc[held["split"] == name, "cluster"].nunique()),
            "frame_states": len(mine),
            "log_frame_states": len(theirs),
            "stride": every[name],
            "frame_every_s": every[name] / rate,
        }
    summary = {
        "log_frame_every_s": int(cfg.camera.stride) / rate,
        "cameras": cameras,
        "splits": per_split,
        "cpu_s": round(cpu_seconds() - cpu0, 1),
    }
    log.info(
        "held-out frames (the log's every %.2f s): %s",
        summary["log_frame_every_s"],
        ", ".join(
            f"{k} every {v['frame_every_s']:g} s: {v['frame_states']} states "
            f"({v['log_frame_states']} in the log)"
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
    return not cfg.source and bool(strides(cfg))


class HeldOutFrames(Stage):
    name = "held-out-frames"
    help = "render the val/test sessions of the synthetic world densely (a frame every 0.5-1 s) for evaluate"
    inputs = (Input("generate"), Input("split"))
    reader = HeldOutFramesReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        subset = {"stride": strides(cfg), "cameras": rendered_cameras(cfg)}
        return cfg.run_name, subset

    def enabled(self, cfg: DictConfig) -> bool:
        return applies(cfg)

    def upstream(self, cfg: DictConfig) -> list[str]:
        return super().upstream(cfg) if applies(cfg) else []

    def check(self, cfg: DictConfig) -> None:
        strides(cfg)

    def run(self, cfg: DictConfig) -> Path:
        if not applies(cfg):
            raise UserError(
                "held-out-frames renders the synthetic world's held-out sessions: it does not apply with "
                "source= (real logs) or no held_out_frames.stride set; evaluate uses the log's frames there"
            )
        path = run_stage(cfg, self.name, build).path
        log.info("held-out-frames: %s", path)
        return path


STAGE = HeldOutFrames()
