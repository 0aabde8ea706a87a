"""`e2e-scale frame-cache`: every frame state's camera frames, decoded and resized once, as uint8.

Keyed by the log folder (through validate), the training resolution and the cameras; ``train`` and
``evaluate`` build it themselves when ``train.frame_cache`` asks for it (``auto``: when it fits
``train.frame_cache_max_gb``), so running this stage by hand is only a way to build it ahead of time.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import DictConfig, OmegaConf

from e2e_scale.errors import UserError
from e2e_scale.logs import io
from e2e_scale.stages import registry
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages.contract import Input, Reader, Stage
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import Artifact, BuildResult, publish

log = logging.getLogger(__name__)


def log_source(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The log folder validate checked, refusing an unusable one."""
    return registry.read("validate", cfg, overrides).usable_source()


def frame_size(cfg: DictConfig, source: Path) -> tuple[int, int]:
    """(width, height) the model sees: train.image_width/height, else the front camera's own size."""
    from e2e_scale.training.inputs import train_image_size

    size = train_image_size(cfg)
    if size is not None:
        return int(size[0]), int(size[1])
    cams = io.read_table(source, "cameras.parquet").set_index("camera")
    missing = [c for c in cfg.cameras.views if c not in cams.index]
    if missing:
        raise UserError(f"cameras={cfg.cameras.name}: {source}/cameras.parquet has no camera(s) {missing}")
    sizes = {(int(cams.at[c, "width"]), int(cams.at[c, "height"])) for c in cfg.cameras.views}
    if len(sizes) > 1:
        raise UserError(
            f"cameras {list(cfg.cameras.views)} differ in size {sizes}; set train.image_width/height"
        )
    return sizes.pop()


def wanted(cfg: DictConfig, n_states: int, size: tuple[int, int]) -> bool:
    """Whether train/evaluate read frames from the cache (``train.frame_cache``: auto | true | false)."""
    from e2e_scale.training import frames as frame_io

    mode = str(cfg.train.frame_cache).lower()
    if mode not in ("auto", "true", "false"):
        raise UserError(f"train.frame_cache={cfg.train.frame_cache}: choose auto, true or false")
    if mode != "auto":
        return mode == "true"
    gb = frame_io.cache_bytes(n_states, len(cfg.cameras.views), size) / 1e9
    return gb <= float(cfg.train.frame_cache_max_gb)


def build(cfg: DictConfig, artifact: Artifact, out: Path, source: Path) -> BuildResult:
    from e2e_scale.training import frames as frame_io

    size = frame_size(cfg, source)
    frames = io.read_table(source, "frames.parquet")
    n = frame_io.build_cache(source, frames, list(cfg.cameras.views), size, out, int(cfg.train.cache_workers))
    gb = frame_io.cache_bytes(n, len(cfg.cameras.views), size) / 1e9
    return BuildResult(
        counts={"frame_states": n},
        summary={"source": str(source), "size": list(size), "cameras": list(cfg.cameras.views), "gb": gb},
    )


def ensure(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The finished cache for this config, built now if missing (never rebuilt by another stage's force)."""
    artifact = artifact_for("frame-cache", cfg, overrides)
    source = log_source(cfg, overrides)
    resolved = OmegaConf.to_yaml(cfg, resolve=True)
    return publish(artifact, resolved, lambda tmp: build(cfg, artifact, tmp, source), force=False)


def open_frames(cfg: DictConfig, keys: pd.DataFrame, overrides: Sequence[str] = ()):
    """Frames for the samples ``keys``: from the cache when wanted, else decoded from the JPEGs."""
    from e2e_scale.training import frames as frame_io

    source = log_source(cfg, overrides)
    size = frame_size(cfg, source)
    frames = io.read_table(source, "frames.parquet")
    n_states = frames.drop_duplicates(["session_id", "state_index"]).shape[0]
    if wanted(cfg, n_states, size):
        return frame_io.CachedFrames(ensure(cfg, overrides), keys)
    return frame_io.JpegFrames(source, frame_io.frame_paths(frames, keys, list(cfg.cameras.views)), size)


class FrameCacheReader(Reader):
    """Frames decoded once at the model's size (uint8), read by train and evaluate."""


class FrameCache(Stage):
    name = "frame-cache"
    help = "decode the camera frames once into a resized uint8 cache (train builds it when it pays)"
    inputs = (Input("validate"),)
    study_step = False  # train and evaluate build it when it pays (train.frame_cache)
    reader = FrameCacheReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        from e2e_scale.training.inputs import train_image_size

        subset = {"size": train_image_size(cfg), "cameras": list(cfg.cameras.views)}
        return f"{cfg.run_name}-{cfg.cameras.name}", subset

    def run(self, cfg: DictConfig) -> Path:
        overrides = task_overrides()
        artifact = artifact_for("frame-cache", cfg, overrides)
        source = log_source(cfg, overrides)
        resolved = OmegaConf.to_yaml(cfg, resolve=True)
        path = publish(
            artifact, resolved, lambda tmp: build(cfg, artifact, tmp, source), force=bool(cfg.force)
        )
        log.info("frame cache: %s", path)
        return path

    def open_frames(self, cfg: DictConfig, keys: pd.DataFrame, overrides: Sequence[str] = ()):
        """Frames for the samples ``keys`` (train and evaluate): the cache when it pays, else the JPEGs."""
        return open_frames(cfg, keys, overrides)


STAGE = FrameCache()
