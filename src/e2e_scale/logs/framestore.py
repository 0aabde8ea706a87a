"""Where a log folder's camera frames live, behind one reader and one writer.

Every stage that reads or writes JPEG bytes goes through this module, so a storage layout (today one file
per frame, ``frames/<session>/<camera>/<state>.jpg``) is one class here and not a path join in each stage.
A reader is addressed by the ``path`` column of ``frames.parquet``; the extra columns a writer returns for
each frame (none for one file per frame) go into that table's row.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from e2e_scale.logs import io


class FrameReader(Protocol):
    """Reads one frame's encoded bytes by its ``frames.parquet`` path; picklable (sent to workers)."""

    def read(self, path: str) -> bytes: ...


class FrameWriter(Protocol):
    """Writes one task's frames; ``close`` makes them durable. Returns each frame's ``frames.parquet`` row."""

    def write(self, session_id: str, camera: str, state_index: int, data: bytes) -> dict[str, object]: ...

    def place(self, session_id: str, camera: str, state_index: int, source: Path) -> dict[str, object]: ...

    def close(self) -> None: ...


class FileFrames:
    """One JPEG file per frame under the log folder."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)

    def read(self, path: str) -> bytes:
        return (self.log_dir / path).read_bytes()


class FileFrameWriter:
    """Writes one file per frame; ``link``: place source files as hard links where the file system allows."""

    def __init__(self, log_dir: Path, link: bool = True) -> None:
        self.log_dir, self.link = Path(log_dir), link

    def _dest(self, session_id: str, camera: str, state_index: int) -> tuple[str, Path]:
        rel = io.frame_path(session_id, camera, int(state_index))
        dest = self.log_dir / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        return rel, dest

    def write(self, session_id: str, camera: str, state_index: int, data: bytes) -> dict[str, object]:
        rel, dest = self._dest(session_id, camera, state_index)
        dest.write_bytes(data)
        return {"path": rel}

    def place(self, session_id: str, camera: str, state_index: int, source: Path) -> dict[str, object]:
        rel, dest = self._dest(session_id, camera, state_index)
        if self.link:
            try:
                os.link(source, dest)
                return {"path": rel}
            except OSError:
                pass
        shutil.copyfile(source, dest)
        return {"path": rel}

    def close(self) -> None:
        """Files are written as they come; nothing is buffered."""


def open_frames(log_dir: Path) -> FrameReader:
    """The reader of a log folder's frames."""
    return FileFrames(log_dir)


def frame_writer(log_dir: Path, link: bool = True) -> FrameWriter:
    """A writer of frames into ``log_dir`` (one per task: writers of parallel tasks never share a file)."""
    return FileFrameWriter(log_dir, link=link)


def decode_jpeg(data: bytes, size: tuple[int, int] | None = None, where: str = "") -> np.ndarray:
    """Encoded bytes as (H, W, 3) RGB uint8, resized to ``size`` = (width, height) when given (INTER_AREA)."""
    from e2e_scale.errors import UserError

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if img is None:
        raise UserError(f"cannot decode frame {where}; re-run `e2e-scale validate` on the log folder")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
