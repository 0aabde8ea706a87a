"""Camera frames for training: decoded from the JPEGs, or read from a decoded, resized frame cache.

Decoding JPEGs costs ~0.8 ms per 734x270 frame and core, while raw uint8 frames come from a memory map at
well over 10,000/s, so the frame cache (``frames.npy``: (states, cameras, H, W, 3) uint8, one row per
frame state listed in ``index.parquet``) keeps data loading off the critical path. It is its own
artifact, keyed by the log folder, the resolution and the cameras, and shared by every rung and evaluation.
"""

from __future__ import annotations

import logging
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
