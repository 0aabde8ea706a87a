"""Checks of frames.parquet: every frame row refers to a listed session, state and camera, and its file (or
its member of a tar shard, in the sharded layout) is a decodable image of its camera's size.

Frames are probed in a thread pool because ``cv2.imdecode`` and file reads release the GIL.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.logs import framestore
from e2e_scale.logs.checks.defects import Defect, Rows, fmt
from e2e_scale.logs.schema import FRAMES_FILE

_FRAME_BATCH = 256


def check_frame_index(
    frames: pd.DataFrame,
    session_ids: Iterable[str],
    state_keys: pd.DataFrame | None,
    cameras: Iterable[str] | None,
    file: str = FRAMES_FILE,
) -> list[Defect]:
    """Every frame row refers to a listed session, one of its states, and a listed camera.

    ``state_keys``: the (session_id, state_index) pairs of ego_states; None skips that check.
    """
    out: list[Defect] = []
    if frames.empty:
        return out
    sid = frames["session_id"].astype(object)
    rows = Rows(frames, file, session_id=sid)
    known = set(session_ids)
    unknown = ~sid.isin(list(known)).to_numpy()
    out += rows.defects(
        unknown,
        "unknown_session",
        lambda i: f"frame of session {sid.iat[i]!r}, which sessions.parquet does not list",
    )
    if state_keys is not None and "state_index" in frames:
        # (session, state) pairs as int64 keys over the ego table's session codes: no Python tuples
        ego_sid = pd.Categorical(state_keys["session_id"])
        ego_si = state_keys["state_index"].to_numpy(dtype=np.float64, na_value=np.nan)
        ok = (ego_sid.codes >= 0) & np.isfinite(ego_si)
        ego_key = (ego_sid.codes[ok].astype(np.int64) << 32) + ego_si[ok].astype(np.int64)
        fr_codes = pd.Categorical(sid, categories=ego_sid.categories).codes.astype(np.int64)
        fr_si = frames["state_index"].to_numpy(dtype=np.float64, na_value=np.nan)
        valid = (fr_codes >= 0) & np.isfinite(fr_si) & (np.abs(np.nan_to_num(fr_si)) < 2**31)
        fr_key = (fr_codes << 32) + np.where(valid, np.nan_to_num(fr_si), 0).astype(np.int64)
        hit = valid & np.isin(fr_key, ego_key)
        out += rows.defects(
            ~hit & ~unknown,
            "unknown_state_index",
            lambda i: (
                f"frame refers to state_index {fmt(fr_si[i])} that session '{sid.iat[i]}' does not have"
            ),
        )
    if cameras is not None and "camera" in frames:
        cam = frames["camera"].astype(object)
        out += rows.defects(
            ~cam.isin(list(cameras)).to_numpy(),
            "unknown_camera",
            lambda i: f"camera {cam.iat[i]!r} is not in cameras.parquet",
        )
    return out


def _decoded_shape(data: bytes) -> tuple[int, int] | None:
    """(height, width) of an encoded image, None when it does not decode."""
    import cv2

    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    except cv2.error:
        img = None
    return None if img is None else (int(img.shape[0]), int(img.shape[1]))


def _probe_batch(
    root: str, rels: Sequence[str], decode: bool
) -> list[tuple[str, tuple[int, int] | None, str]]:
    """(status, (height, width) or None, detail) per file: 'ok', 'missing' or 'undecodable'."""
    import cv2

    res: list[tuple[str, tuple[int, int] | None, str]] = []
    for rel in rels:
        full = os.path.join(root, rel)
        if not decode:
            res.append(("ok", None, "") if os.path.isfile(full) else ("missing", None, ""))
            continue
        try:
            with open(full, "rb") as fh:
                data = fh.read()
        except FileNotFoundError:
            res.append(("missing", None, ""))
            continue
        except OSError as err:  # a folder, no permission, ...
            res.append(("undecodable", None, f"cannot be read: {err.strerror or err}"))
            continue
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        except cv2.error:
            img = None
        if img is None:
            res.append(("undecodable", None, f"{len(data)} bytes do not decode as an image"))
        else:
            res.append(("ok", (int(img.shape[0]), int(img.shape[1])), ""))
    return res


def _safe_rel(p: Any) -> bool:
    if not isinstance(p, str) or not p or os.path.isabs(p):
        return False
    return ".." not in Path(p).parts


def check_frame_files(
    frames: pd.DataFrame,
    log_dir: Path,
    decode: bool,
    camera_sizes: Mapping[str, tuple[int, int]] | None = None,
    workers: int | None = None,
    file: str = FRAMES_FILE,
) -> list[Defect]:
    """Every frame's JPEG exists and (``decode``) decodes, at the size of its camera.

    Files are read whole with plain reads and decoded from memory, in batches over a thread pool.
    ``camera_sizes``: camera -> (width, height); None skips the size check.
    """
    out: list[Defect] = []
    if frames.empty or "path" not in frames:
        return out
    if set(framestore.SHARD_COLUMNS) <= set(frames.columns):
        return check_shard_frames(frames, log_dir, decode, camera_sizes, workers, file)
    rows = Rows(frames, file, session_id=frames["session_id"])
    paths = frames["path"].astype(object).to_numpy()
    cams = frames["camera"].astype(object).to_numpy() if "camera" in frames else np.full(len(frames), None)
    safe = np.fromiter((_safe_rel(p) for p in paths), dtype=bool, count=len(paths))
    out += rows.defects(
        ~safe,
        "bad_frame_path",
        lambda i: f"path {paths[i]!r} must be relative to the log folder and stay inside it",
    )
    todo = np.flatnonzero(safe)
    root = str(log_dir)
    workers = workers or min(16, os.cpu_count() or 1)  # decoding is CPU-bound; more threads only contend
    batches = [todo[k : k + _FRAME_BATCH] for k in range(0, len(todo), _FRAME_BATCH)]
    at: list[int] = []
    checks: list[str] = []
    messages: list[str] = []
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = pool.map(lambda b: _probe_batch(root, [paths[i] for i in b], decode), batches)
        for batch, res in zip(batches, results, strict=True):
            for i, (status, shape, detail) in zip(batch, res, strict=True):
                if status == "missing":
                    check, message = "missing_frame", f"{paths[i]} does not exist"
                elif status == "undecodable":
                    check, message = "undecodable_frame", f"{paths[i]}: {detail}"
                elif shape is not None and camera_sizes is not None and cams[i] in camera_sizes:
                    w, h = camera_sizes[cams[i]]
                    if shape == (h, w):
                        continue
                    check = "frame_size_mismatch"
                    message = f"{paths[i]} is {shape[1]}x{shape[0]}, camera '{cams[i]}' is {w}x{h}"
                else:
                    continue
                at.append(i)
                checks.append(check)
                messages.append(message)
    return out + rows.at(np.array(at, dtype=np.int64), checks, messages)


def _probe_shard(
    root: Path, shard: str, members: Sequence[str], offsets: np.ndarray, sizes: np.ndarray, decode: bool
) -> tuple[str, list[tuple[str, tuple[int, int] | None, str]]]:
    """('ok' | 'missing' | 'unreadable: why', one (status, (height, width) or None, detail) per member)."""
    import tarfile

    full = root / shard
    if not full.is_file():
        return "missing", []
    try:
        index = framestore.shard_members(full)
        length = full.stat().st_size
    except (tarfile.TarError, OSError) as err:
        return f"unreadable: {err}", []
    res: list[tuple[str, tuple[int, int] | None, str]] = []
    with open(full, "rb") as fh:
        for name, offset, size in zip(members, offsets.tolist(), sizes.tolist(), strict=True):
            where = index.get(name)
            if where is None:
                res.append(("missing", None, f"{name} is not a member of shard {shard}"))
            elif where != (offset, size):
                res.append(
                    (
                        "index",
                        None,
                        f"{name} in shard {shard}: frames.parquet says offset {offset} size {size}, the "
                        f"shard holds it at offset {where[0]} with {where[1]} bytes",
                    )
                )
            elif offset + size > length:
                res.append(("undecodable", None, f"{name} runs past the end of shard {shard} (truncated)"))
            elif not decode:
                res.append(("ok", None, ""))
            else:
                fh.seek(offset)
                shape = _decoded_shape(fh.read(size))
                detail = f"{name} in shard {shard}: {size} bytes do not decode as an image"
                res.append(("ok", shape, "") if shape is not None else ("undecodable", None, detail))
    return "ok", res


def check_shard_frames(
    frames: pd.DataFrame,
    log_dir: Path,
    decode: bool,
    camera_sizes: Mapping[str, tuple[int, int]] | None = None,
    workers: int | None = None,
    file: str = FRAMES_FILE,
) -> list[Defect]:
    """The sharded layout: every frame's shard exists and is a tar archive, its member is there at the
    offset and size of ``frames.parquet``, and (``decode``) decodes at its camera's size.

    A missing or unreadable shard is one defect per session and shard (at the session's first row in it,
    naming the count), not one per member; the other defects name the shard and the member.
    """
    rows = Rows(frames, file, session_id=frames["session_id"])
    shard = frames["shard"].astype(object).to_numpy()
    paths = frames["path"].astype(object).to_numpy()
    offsets = pd.to_numeric(frames["offset"], errors="coerce").fillna(-1).to_numpy(np.int64)
    sizes = pd.to_numeric(frames["size"], errors="coerce").fillna(-1).to_numpy(np.int64)
    cams = frames["camera"].astype(object).to_numpy() if "camera" in frames else np.full(len(frames), None)
    safe = np.fromiter((_safe_rel(p) for p in shard), dtype=bool, count=len(shard))
    out = rows.defects(
        ~safe,
        "bad_frame_path",
        lambda i: f"shard {shard[i]!r} must be relative to the log folder and stay inside it",
    )
    if {"camera", "state_index"} <= set(frames.columns):  # readers find a member by its name's key
        st = pd.to_numeric(frames["state_index"], errors="coerce").to_numpy()
        want = [
            framestore.member_name(s, c, t) if np.isfinite(t) else None
            for s, c, t in zip(frames["session_id"].astype(object), cams, st, strict=True)
        ]
        out += rows.defects(
            np.fromiter((p != w for p, w in zip(paths, want, strict=True)), bool, len(paths)),
            "bad_frame_path",
            lambda i: f"path {paths[i]!r} of a frame in a shard must be its member name {want[i]!r}",
        )
    groups = pd.Series(np.flatnonzero(safe)).groupby(shard[safe], sort=False).agg(list)
    sid = frames["session_id"].astype(object).to_numpy()
    at: list[int] = []
    checks: list[str] = []
    messages: list[str] = []

    def probe(item: tuple[str, list[int]]):
        name, idx = item
        i = np.asarray(idx)
        return name, i, _probe_shard(Path(log_dir), name, paths[i], offsets[i], sizes[i], decode)

    with ThreadPoolExecutor(max_workers=workers or min(16, os.cpu_count() or 1)) as pool:
        for name, i, (status, res) in pool.map(probe, groups.items()):
            if status != "ok":
                code = "missing_shard" if status == "missing" else "unreadable_shard"
                why = "does not exist" if status == "missing" else f"is not a tar archive ({status[12:]})"
                for s in dict.fromkeys(sid[i]):
                    mine = i[sid[i] == s]
                    at.append(int(mine[0]))
                    checks.append(code)
                    messages.append(f"shard {name} {why}: {len(mine)} frame(s) of session {s} are in it")
                continue
            for k, (st, shape, detail) in zip(i, res, strict=True):
                if st == "ok":
                    if shape is None or camera_sizes is None or cams[k] not in camera_sizes:
                        continue
                    w, h = camera_sizes[cams[k]]
                    if shape == (h, w):
                        continue
                    st = "size"
                    detail = (
                        f"{paths[k]} in shard {name} is {shape[1]}x{shape[0]}, camera '{cams[k]}' is {w}x{h}"
                    )
                at.append(int(k))
                checks.append(
                    {
                        "missing": "missing_frame",
                        "index": "shard_index_mismatch",
                        "undecodable": "undecodable_frame",
                        "size": "frame_size_mismatch",
                    }[st]
                )
                messages.append(detail)
    order = np.argsort(np.asarray(at, dtype=np.int64), kind="stable")
    return out + rows.at(
        np.asarray(at, dtype=np.int64)[order], [checks[j] for j in order], [messages[j] for j in order]
    )
