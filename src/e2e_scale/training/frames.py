"""Camera frames for training: decoded from the JPEGs, or read from a decoded, resized frame cache.

Decoding JPEGs costs ~0.8 ms per 734x270 frame and core, while raw uint8 frames come from a memory map at
well over 10,000/s, so the frame cache (``frames.npy``: (states, cameras, H, W, 3) uint8, one row per
frame state listed in ``index.parquet``) keeps data loading off the critical path. It is its own
artifact, keyed by the log folder, the resolution and the cameras, and shared by every rung and evaluation.
It is used only where it fits (:func:`decide_cache`); elsewhere frames are decoded on the fly.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from e2e_scale.errors import UserError
from e2e_scale.logs.framestore import decode_jpeg, open_frames

log = logging.getLogger(__name__)

CACHE_ARRAY = "frames.npy"
CACHE_INDEX = "index.parquet"


def frame_paths(frames: pd.DataFrame, keys: pd.DataFrame, cameras: Sequence[str]) -> np.ndarray:
    """(len(keys), len(cameras)) relative JPEG paths of frame states ``keys`` (session_id, state_index)."""
    f = frames[frames["camera"].isin(list(cameras))]
    wide = f.pivot_table(
        index=["session_id", "state_index"], columns="camera", values="path", aggfunc="first"
    )
    idx = pd.MultiIndex.from_frame(keys[["session_id", "state_index"]])
    paths = wide.reindex(idx)[list(cameras)]
    if paths.isna().to_numpy().any():
        raise UserError("a frame state lacks a camera frame; rebuild the samples (frames.parquet changed?)")
    return paths.to_numpy(dtype=object)


class JpegFrames:
    """Frames decoded from the log folder on every read (workers parallelise it)."""

    def __init__(self, source: Path, paths: np.ndarray, size: tuple[int, int] | None) -> None:
        self.source, self.paths, self.size = Path(source), paths, size
        self.store = open_frames(self.source)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> np.ndarray:
        return np.stack([decode_jpeg(self.store.read(p), self.size, where=p) for p in self.paths[i]])


class CachedFrames:
    """Frames from a frame cache artifact: rows of a read-only memory map (opened lazily, per worker)."""

    def __init__(self, cache_dir: Path, keys: pd.DataFrame) -> None:
        self.array_path = Path(cache_dir) / CACHE_ARRAY
        index = pd.read_parquet(Path(cache_dir) / CACHE_INDEX)
        pos = pd.MultiIndex.from_frame(index[["session_id", "state_index"]]).get_indexer(
            pd.MultiIndex.from_frame(keys[["session_id", "state_index"]])
        )
        if (pos < 0).any():
            raise UserError(f"frame cache {cache_dir} lacks {int((pos < 0).sum())} frame states; rebuild it")
        self.rows = index["row"].to_numpy()[pos]
        self._array: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.rows)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_array": None}  # workers reopen the map instead of pickling it

    def __getitem__(self, i: int) -> np.ndarray:
        if self._array is None:
            self._array = np.load(self.array_path, mmap_mode="r")
        return np.array(self._array[self.rows[i]])  # a writable copy of the mapped row


def cache_bytes(n_states: int, n_cameras: int, size: tuple[int, int]) -> int:
    return n_states * n_cameras * size[0] * size[1] * 3


#: ``train.frame_cache_budget_gb=auto``: the cache may take this share of the free disk at the artifact
#: root (the rest is left to the study's other artifacts and checkpoints) ...
DISK_SHARE = 0.5
#: ... and of the machine's RAM, so that the page cache can hold the whole memory map beside the training
#: processes: a map larger than that is read from disk in random order every epoch, slower than decoding.
RAM_SHARE = 0.5


def decide_cache(
    mode: str, budget_gb: str | float, n_bytes: int, free_disk: int, ram: int, built: bool = False
) -> dict:
    """Whether train/evaluate read frames from the cache, with the figures that decided it (pure).

    ``mode`` (``train.frame_cache``): ``false`` never, ``true`` always (refused when an unbuilt cache
    cannot be written: ``n_bytes`` > ``free_disk``), ``auto`` when the cache *fits*: ``n_bytes`` <= the
    budget and, unless it is already ``built``, <= the free disk. The budget is ``budget_gb`` x 1e9 bytes,
    or with ``auto`` min(DISK_SHARE x free disk (the disk figure counts only while unbuilt), RAM_SHARE x
    RAM), i.e. the cache leaves half the disk free and the page cache can hold it.
    """
    mode, budget = str(mode).lower(), str(budget_gb).lower()
    if mode not in ("auto", "true", "false"):
        raise UserError(f"train.frame_cache={mode}: choose auto, true or false")
    figures = {
        "cache_gb": round(n_bytes / 1e9, 3),
        "free_disk_gb": round(free_disk / 1e9, 3),
        "ram_gb": round(ram / 1e9, 3),
        "built": bool(built),
    }
    if budget == "auto":
        limit = RAM_SHARE * ram if built else min(DISK_SHARE * free_disk, RAM_SHARE * ram)
        rule = f"auto: {RAM_SHARE:g} x RAM" + ("" if built else f", {DISK_SHARE:g} x free disk")
    else:
        try:
            limit = float(budget) * 1e9
        except ValueError:
            raise UserError(f"train.frame_cache_budget_gb={budget_gb}: a size in GB or auto") from None
        rule = "train.frame_cache_budget_gb"
        if limit < 0:
            raise UserError(f"train.frame_cache_budget_gb={budget_gb} must be >= 0 (or auto)")
    on_disk = built or n_bytes <= free_disk
    figures["budget_gb"] = round(limit / 1e9, 3)
    if mode == "true" and not on_disk:
        raise UserError(
            f"train.frame_cache=true: the frame cache needs {n_bytes / 1e9:.1f} GB but the artifact root "
            f"has {free_disk / 1e9:.1f} GB free; free disk or use train.frame_cache=auto"
        )
    if mode != "auto":
        use, why = mode == "true", f"train.frame_cache={mode}"
    else:
        use = n_bytes <= limit and on_disk
        verb = "fits" if use else "exceeds"
        why = f"{n_bytes / 1e9:.3g} GB {verb} the budget {limit / 1e9:.3g} GB ({rule})"
    return {"use_cache": use, "mode": mode, "reason": why, **figures}


def free_disk_bytes(path: Path) -> int:
    """Free bytes of the file system that holds ``path`` (its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return int(shutil.disk_usage(p).free)


def ram_bytes() -> int:
    """The machine's RAM, or the cgroup's memory limit where it is lower (the page cache counts to it)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(limit_file).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return int(total)


def build_cache(
    source: Path, frames: pd.DataFrame, cameras: Sequence[str], size: tuple[int, int], out: Path, workers: int
) -> int:
    """Decode every frame state with all ``cameras`` into ``out/frames.npy``; returns the state count."""
    f = frames[frames["camera"].isin(list(cameras))]
    n_cam = f.groupby(["session_id", "state_index"])["camera"].nunique()
    keys = n_cam[n_cam == len(cameras)].index.to_frame(index=False)
    keys = keys.sort_values(["session_id", "state_index"], kind="stable").reset_index(drop=True)
    paths = frame_paths(frames, keys, cameras)
    w, h = size
    store = open_frames(Path(source))
    arr = np.lib.format.open_memmap(
        out / CACHE_ARRAY, mode="w+", dtype=np.uint8, shape=(len(keys), len(cameras), h, w, 3)
    )

    def one(i: int) -> None:
        for j, p in enumerate(paths[i]):
            arr[i, j] = decode_jpeg(store.read(p), size, where=p)

    with ThreadPoolExecutor(max(1, workers)) as pool:  # cv2 releases the GIL while decoding
        list(
            tqdm(
                pool.map(one, range(len(keys)), chunksize=64),
                total=len(keys),
                desc="frame cache",
                unit="state",
            )
        )
    arr.flush()
    keys.assign(row=np.arange(len(keys), dtype=np.int64)).to_parquet(out / CACHE_INDEX, index=False)
    return len(keys)
