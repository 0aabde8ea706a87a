"""Where a log folder's camera frames live, behind one reader and one writer.

Every stage that reads or writes JPEG bytes goes through this module, so a storage layout is one class here
and not a path join in each stage. Two layouts (docs/data-format.md):

* ``files``: one JPEG file per frame, ``frames/<session>/<camera>/<state:06d>.jpg`` (small logs);
* ``shards``: tar shards ``frames/<first session>-<first state:06d>.tar`` of about ``shard_bytes`` each, the
  layout WebDataset-style loaders read (members ``<session>/<state:06d>.<camera>.jpg``, a sample's cameras
  adjacent, a sample never split over two shards), indexed by ``frames.parquet``'s ``shard``, ``offset``
  and ``size`` columns so one frame is one ``pread``.

A reader is addressed by the ``path`` column of ``frames.parquet`` (the member name in a shard); the extra
columns a writer returns for each frame go into that table's row. :func:`open_frames` tells the layout from
``frames.parquet`` itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import io as _bytes_io
import json
import os
import shutil
import tarfile
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Protocol

import numpy as np
import pandas as pd

from e2e_scale.logs import io
from e2e_scale.logs.schema import FRAMES_FILE as FRAMES_TABLE

LAYOUTS = ("files", "shards")
#: the columns a shard writer adds to frames.parquet: shard file (relative to the log folder), the member's
#: data offset in it and its length [bytes]
SHARD_COLUMNS = ("shard", "offset", "size")
#: a shard closes at the first sample boundary past this size [bytes]
DEFAULT_SHARD_BYTES = 1 << 30
#: the WebDataset (wids) shard list of a sharded log, beside its shards
SHARD_INDEX = "shardindex.json"
#: the folder (in this user's folder under the system's temp folder, TMPDIR: ``owned.user_temp_dir``) where
#: a sharded log's frame index is kept as .npy files each process memory-maps: one copy in the page cache
#: for all the processes of a machine
INDEX_CACHE = "shardindex"
_BLOCK = tarfile.BLOCKSIZE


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


def member_name(session_id: str, camera: str, state_index: int) -> str:
    """A frame's member name in a shard: WebDataset's sample key ``<session>/<state>``, extension
    ``<camera>.jpg``, so a loader groups one state's cameras into one sample."""
    return f"{session_id}/{int(state_index):06d}.{camera}.jpg"


class ShardFrameWriter:
    """Writes one task's frames into tar shards of its own (``frames/<first session>-<first state>.tar``).

    A shard is written under a temporary name and renamed when it is finished (past ``shard_bytes`` at a
    sample boundary, or at :meth:`close`), so no reader ever sees half a shard. Frames of one sample
    (session, state) must come together: that keeps a sample in one shard and its members adjacent.
    """

    def __init__(self, log_dir: Path, shard_bytes: int = DEFAULT_SHARD_BYTES) -> None:
        if shard_bytes <= 0:
            raise ValueError(f"shard_bytes={shard_bytes}: need > 0")
        self.log_dir, self.shard_bytes = Path(log_dir), int(shard_bytes)
        self._tar: tarfile.TarFile | None = None
        self._rel = ""
        self._tmp: Path | None = None
        self._key: tuple[str, int] | None = None
        self._done: set[tuple[str, int]] = set()  # samples of the open shard already written

    def _open(self, session_id: str, state_index: int) -> None:
        self._rel = f"{io.FRAMES_DIR}/{session_id}-{state_index:06d}.tar"
        final = self.log_dir / self._rel
        final.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
        self._tar = tarfile.open(self._tmp, "w", format=tarfile.PAX_FORMAT)  # noqa: SIM115 (closed at _finish)
        self._done = set()

    def _finish(self) -> None:
        if self._tar is None or self._tmp is None:
            return
        self._tar.close()
        os.replace(self._tmp, self.log_dir / self._rel)
        self._tar, self._tmp = None, None

    def write(self, session_id: str, camera: str, state_index: int, data: bytes) -> dict[str, object]:
        key = (str(session_id), int(state_index))
        if key != self._key:
            if key in self._done:
                raise ValueError(f"frames of sample {key} came apart: write one state's cameras together")
            if self._key is not None:
                self._done.add(self._key)
            if self._tar is not None and self._tar.offset >= self.shard_bytes:
                self._finish()
            if self._tar is None:
                self._open(*key)
            self._key = key
        assert self._tar is not None
        name = member_name(session_id, camera, state_index)
        info = tarfile.TarInfo(name)
        info.size, info.mode, info.mtime = len(data), 0o444, 0  # no wall time: the same frames, same bytes
        self._tar.addfile(info, _bytes_io.BytesIO(data))
        offset = self._tar.offset - -(-len(data) // _BLOCK) * _BLOCK  # the data's start, after its header
        return {"path": name, "shard": self._rel, "offset": int(offset), "size": len(data)}

    def place(self, session_id: str, camera: str, state_index: int, source: Path) -> dict[str, object]:
        return self.write(session_id, camera, state_index, Path(source).read_bytes())

    def close(self) -> None:
        """Finish the open shard (end-of-archive blocks) and rename it into place."""
        self._finish()
        self._key, self._done = None, set()


class ShardFrames:
    """Frames from a log folder's tar shards: one ``pread`` at the offset ``frames.parquet`` records.

    The index is read from ``frames.parquet`` on first use as sorted int64 keys (session, state, camera)
    with the shard, offset and size of each: ~28 bytes per frame (a dict of paths would take ~300), found
    by binary search from the member name. It is kept as .npy files under :data:`INDEX_CACHE` (keyed by
    the table's path, size and time) and memory-mapped, so the processes of a machine (DataLoader
    workers, ranks) share one copy instead of loading it each; pickling sends a mapped index as its
    folder, not its arrays. Shard files are opened lazily in each process: pickling sends no open file,
    so a DataLoader worker opens its own; ``pread`` keeps reads safe in a thread pool.
    """

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self._index: _ShardIndex | None = None
        self._fds: dict[int, int] = {}
        self._lock = threading.Lock()  # the frame cache reads from a thread pool: one load, one fd a shard

    def __getstate__(self) -> dict:
        mapped = self._index is not None and self._index.mapped
        return {**self.__dict__, "_fds": {}, "_lock": None, "_index": None if mapped else self._index}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _lock=threading.Lock())

    def __del__(self) -> None:
        for fd in getattr(self, "_fds", {}).values():
            with contextlib.suppress(OSError):
                os.close(fd)

    def _load(self) -> _ShardIndex:
        with self._lock:
            if self._index is None:
                self._index = _ShardIndex.read(self.log_dir)
            return self._index

    def locate(self, path: str) -> tuple[str, int, int]:
        """(shard relative to the log folder, data offset, size) of a frame; KeyError when not indexed."""
        index = self._index if self._index is not None else self._load()
        code, offset, size = index.find(path)
        return index.shards[code], offset, size

    def _open(self, code: int) -> int:
        from e2e_scale.errors import UserError

        with self._lock:
            if code not in self._fds:
                assert self._index is not None
                shard = self.log_dir / self._index.shards[code]
                try:
                    self._fds[code] = os.open(shard, os.O_RDONLY)
                except FileNotFoundError:
                    raise UserError(
                        f"frame shard {shard} is missing; re-run `e2e-scale validate` on {self.log_dir}"
                    ) from None
            return self._fds[code]

    def read(self, path: str) -> bytes:
        from e2e_scale.errors import UserError

        index = self._index if self._index is not None else self._load()
        try:
            code, offset, size = index.find(path)
        except KeyError:
            raise UserError(
                f"frame {path} is not in {self.log_dir / FRAMES_TABLE}; rebuild the samples or re-run "
                "`e2e-scale validate`"
            ) from None
        fd = self._fds.get(code)
        if fd is None:
            fd = self._open(code)
        data = os.pread(fd, size, offset)  # no shared file position: safe from threads
        if len(data) != size:
            raise UserError(f"frame {path}: shard {index.shards[code]} is truncated; re-run validate")
        return data


class _ShardIndex:
    """Sorted (session, state, camera) keys of a sharded log's frames and where each frame lies."""

    def __init__(self, table: pd.DataFrame) -> None:
        sess = pd.Categorical(table["session_id"].astype(str))
        cam = pd.Categorical(table["camera"].astype(str))
        shard = pd.Categorical(table["shard"].astype(str))
        self.sessions = {str(c): i for i, c in enumerate(sess.categories)}
        self.cameras = {str(c): i for i, c in enumerate(cam.categories)}
        self.shards = [str(c) for c in shard.categories]
        keys = self._key(sess.codes, table["state_index"].to_numpy(np.int64), cam.codes)
        order = np.argsort(keys, kind="stable")
        self.keys = keys[order]
        self.shard = shard.codes.astype(np.int32)[order]
        self.offset = table["offset"].to_numpy(np.int64)[order]
        self.size = table["size"].to_numpy(np.int64)[order]

    @staticmethod
    def _key(session: np.ndarray | int, state: np.ndarray | int, camera: np.ndarray | int) -> np.ndarray:
        """session in the high 32 bits, the state in 24 and the camera in 8 (states < 16.7 M a session)."""
        return (np.int64(session) << 32) | (np.int64(state) << 8) | np.int64(camera)

    mapped = False  # True when the arrays are memory-mapped from the index cache
    ARRAYS = ("keys", "shard", "offset", "size")

    @classmethod
    def read(cls, log_dir: Path) -> _ShardIndex:
        """The log's index, memory-mapped from the cache (built and cached on first use); held in this
        process only where the cache cannot be written. A cached index that is not this user's own, or
        that others can write (``owned.trusted``), is never read: it is removed and built again."""
        folder = cls.cache_folder(log_dir)
        if folder is not None and os.path.lexists(folder):
            with contextlib.suppress(OSError, ValueError, KeyError):
                return cls.load(folder)
            if not os.path.islink(folder):  # ours but damaged or opened to others: built afresh
                shutil.rmtree(folder, ignore_errors=True)
        columns = ["session_id", "state_index", "camera", *SHARD_COLUMNS]
        index = cls(io.read_table(log_dir, FRAMES_TABLE, columns=columns))
        if folder is None:
            return index
        with contextlib.suppress(OSError, ValueError, KeyError):
            index.save(folder)
            return cls.load(folder)
        return index

    @staticmethod
    def cache_folder(log_dir: Path) -> Path | None:
        """The cache folder of a log's index: a new one whenever ``frames.parquet`` changes; under this
        user's own temp folder (None where there is none: no cache)."""
        from e2e_scale.owned import user_temp_dir

        stamp = [
            f"{p.resolve()}|{st.st_size}|{st.st_mtime_ns}"
            for p in io.table_files(log_dir, FRAMES_TABLE)
            for st in [p.stat()]
        ]
        key = hashlib.sha1("\n".join(stamp).encode()).hexdigest()[:20]
        root = user_temp_dir(INDEX_CACHE)
        return None if root is None else root / key

    def save(self, folder: Path) -> None:
        """Write the arrays and names into ``folder`` (a temporary sibling renamed: all or nothing)."""
        tmp = folder.with_name(f".{folder.name}-{os.getpid()}-{threading.get_ident()}")
        tmp.mkdir(parents=True, exist_ok=True)
        try:
            for name in self.ARRAYS:
                np.save(tmp / f"{name}.npy", np.ascontiguousarray(getattr(self, name)))
            names = {"sessions": list(self.sessions), "cameras": list(self.cameras), "shards": self.shards}
            (tmp / "names.json").write_text(json.dumps(names))
            for p in tmp.iterdir():  # whatever the umask: readable, writable by this user alone (owned.py)
                p.chmod(0o644)
            tmp.chmod(0o755)
            with contextlib.suppress(OSError):  # another process may have written it first: theirs stays
                os.replace(tmp, folder)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    @classmethod
    def load(cls, folder: Path) -> _ShardIndex:
        from e2e_scale.owned import trusted

        files = [folder / f"{name}.npy" for name in cls.ARRAYS] + [folder / "names.json"]
        if not trusted("frame-shard index cache", folder, files):
            raise ValueError(f"{folder}: not this user's own cache")
        names = json.loads((folder / "names.json").read_text())
        index = cls.__new__(cls)
        index.sessions = {s: i for i, s in enumerate(names["sessions"])}
        index.cameras = {c: i for i, c in enumerate(names["cameras"])}
        index.shards = list(names["shards"])
        for name in cls.ARRAYS:
            setattr(index, name, np.load(folder / f"{name}.npy", mmap_mode="r"))
        if not len({len(getattr(index, n)) for n in cls.ARRAYS}) == 1:
            raise ValueError(f"{folder}: index arrays of different lengths")
        index.mapped = True
        return index

    def find(self, path: str) -> tuple[int, int, int]:
        """(shard code, offset, size) of member ``<session>/<state:06d>.<camera>.jpg``; KeyError if absent."""
        try:
            session, base = path.rsplit("/", 1)
            state, camera, _ext = base.split(".", 2)
            key = int(self._key(self.sessions[session], int(state), self.cameras[camera]))
        except (ValueError, KeyError):
            raise KeyError(path) from None
        i = int(np.searchsorted(self.keys, key))
        if i >= len(self.keys) or self.keys[i] != key:
            raise KeyError(path)
        return int(self.shard[i]), int(self.offset[i]), int(self.size[i])


def layout_of(log_dir: Path) -> str:
    """``shards`` when ``frames.parquet`` carries the shard index columns, else ``files``."""
    import pyarrow.parquet as pq

    files = io.table_files(log_dir, FRAMES_TABLE)
    if not files or not files[0].is_file():
        return "files"
    names = set(pq.read_schema(files[0]).names)
    return "shards" if set(SHARD_COLUMNS) <= names else "files"


def open_frames(log_dir: Path) -> FrameReader:
    """The reader of a log folder's frames, in the layout its ``frames.parquet`` records."""
    return ShardFrames(log_dir) if layout_of(log_dir) == "shards" else FileFrames(log_dir)


def check_layout(layout: str, where: str = "frames.layout") -> str:
    from e2e_scale.errors import UserError

    if layout not in LAYOUTS:
        raise UserError(f"{where}={layout}: choose {' or '.join(LAYOUTS)}")
    return layout


def shard_bytes_of(shard_mb: float) -> int:
    """``frames.shard_mb`` [MB] as bytes; one line when it is not positive."""
    from e2e_scale.errors import UserError

    if not shard_mb > 0:
        raise UserError(f"frames.shard_mb={shard_mb}: need > 0 MB per shard")
    return max(1, round(float(shard_mb) * 1e6))


def key_of(layout: str, shard_mb: float) -> dict[str, object] | None:
    """What a frames setting adds to a writing stage's key: nothing for the default one-file-per-frame
    layout (its artifacts keep their keys), the layout and shard size otherwise."""
    if check_layout(layout) == "files":
        return None
    return {"layout": layout, "shard_mb": float(shard_mb)}


def frame_writer(
    log_dir: Path, link: bool = True, layout: str = "files", shard_bytes: int = DEFAULT_SHARD_BYTES
) -> FrameWriter:
    """A writer of frames into ``log_dir`` (one per task: writers of parallel tasks never share a file)."""
    if check_layout(layout) == "shards":
        return ShardFrameWriter(log_dir, shard_bytes)
    return FileFrameWriter(log_dir, link=link)


def write_shard_index(log_dir: Path, frames: pd.DataFrame) -> None:
    """``frames/shardindex.json``: the shards and their sample counts in the format of WebDataset's
    indexed reader (``wids.ShardListDataset``), so such a loader reads a sharded log as it is."""
    if "shard" not in frames or frames.empty:
        return
    samples = frames.drop_duplicates(["shard", "session_id", "state_index"])
    counts = samples.groupby("shard", sort=False).size()
    shardlist = [
        {"url": str(Path(s).relative_to(io.FRAMES_DIR)), "nsamples": int(n)} for s, n in counts.items()
    ]
    doc = {"__kind__": "wids-shard-index-v1", "wids_version": 1, "shardlist": shardlist}
    path = Path(log_dir) / io.FRAMES_DIR / SHARD_INDEX
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))


def shard_members(path: Path) -> dict[str, tuple[int, int]]:
    """member name -> (data offset, size) from a shard's tar headers (validate compares the index with it).

    A truncated shard gives the members whose headers survive (their data may still be cut: compare the
    offsets with the file's length). Raises ``tarfile.ReadError`` when the file is not a tar archive.
    """
    out: dict[str, tuple[int, int]] = {}
    try:
        with tarfile.open(path, "r:") as tar:
            for m in tar:
                if m.isfile():
                    out[m.name] = (int(m.offset_data), int(m.size))
    except tarfile.ReadError:
        if not out:
            raise
    return out


def sample_order(frames: pd.DataFrame, cameras: Iterable[str] | None = None) -> np.ndarray:
    """Row positions of ``frames`` with each (session, state)'s cameras together, sessions in their order
    of appearance, states ascending: the order a shard writer needs."""
    sess = pd.Categorical(frames["session_id"], categories=list(dict.fromkeys(frames["session_id"])))
    cams = list(cameras) if cameras is not None else list(dict.fromkeys(frames["camera"]))
    cam = pd.Categorical(frames["camera"], categories=cams).codes
    return np.lexsort((cam, frames["state_index"].to_numpy(), sess.codes))


def decode_jpeg(data: bytes, size: tuple[int, int] | None = None, where: str = "") -> np.ndarray:
    """Encoded bytes as (H, W, 3) RGB uint8, resized to ``size`` = (width, height) when given (INTER_AREA)."""
    import cv2  # here, not at import: `e2e-scale --help` loads no image library

    from e2e_scale.errors import UserError

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if img is None:
        raise UserError(f"cannot decode frame {where}; re-run `e2e-scale validate` on the log folder")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
