"""`e2e-scale frame-cache`: every frame state's camera frames, decoded and resized once, as uint8.

Keyed by the log folder (through validate), the training resolution and the cameras; ``train`` and
``evaluate`` build it themselves when ``train.frame_cache`` asks for it (``auto``: when it fits
``train.frame_cache_budget_gb``, see ``training.frames.decide_cache``), so running this stage by hand is
only a way to build it ahead of time. Without the cache, frames are decoded on the fly: by cv2 in the
data-loading workers, or (``train.decode``, ``auto`` on CUDA) batched on the device (``training.decode``).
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


def decision(cfg: DictConfig, n_states: int, size: tuple[int, int], built: bool) -> dict:
    """Where train/evaluate get frames (the cache or JPEGs decoded on cpu/gpu), with the figures that
    decided it: recorded in the run's manifest."""
    from e2e_scale.training import frames as frame_io
    from e2e_scale.training.decode import resolve_decode
    from e2e_scale.training.precision import device_kind

    t = cfg.train
    n_bytes = frame_io.cache_bytes(n_states, len(cfg.cameras.views), size)
    free = frame_io.free_disk_bytes(Path(str(cfg.paths.root)))
    doc = frame_io.decide_cache(
        str(t.frame_cache), t.frame_cache_budget_gb, n_bytes, free, frame_io.ram_bytes(), built
    )
    decode = resolve_decode(str(t.decode), device_kind(str(t.device)))
    doc["source"] = "cache" if doc["use_cache"] else f"jpeg, decoded on {decode}"
    doc["decode"] = None if doc["use_cache"] else decode
    log.info(
        "frames: %s (%s; cache %.3g GB, budget %.3g GB, free disk %.3g GB, RAM %.3g GB)",
        doc["source"],
        doc["reason"],
        doc["cache_gb"],
        doc["budget_gb"],
        doc["free_disk_gb"],
        doc["ram_gb"],
    )
    return doc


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
    """Frames for the samples ``keys``: from the cache where it fits, else the JPEGs (decoded in the
    workers, or read as bytes for the device to decode); ``.info`` holds the decision and its figures."""
    from e2e_scale.training import frames as frame_io
    from e2e_scale.training.decode import EncodedFrames

    source = log_source(cfg, overrides)
    size = frame_size(cfg, source)
    frames = io.read_table(source, "frames.parquet")
    n_states = frames.drop_duplicates(["session_id", "state_index"]).shape[0]
    built = artifact_for("frame-cache", cfg, overrides).complete
    info = decision(cfg, n_states, size, built)
    if info["use_cache"]:
        out = frame_io.CachedFrames(ensure(cfg, overrides), keys)
    else:
        paths = frame_io.frame_paths(frames, keys, list(cfg.cameras.views))
        kind = EncodedFrames if info["decode"] == "gpu" else frame_io.JpegFrames
        out = kind(source, paths, size)
    out.info = info
    return out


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
