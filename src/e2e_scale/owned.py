"""The one rule for reading back what this program wrote to disk: a cache entry or a shard part is used
only when it is this user's own and nobody else can write it.

Fleet studies run on cluster nodes and scratch folders other users can write to. A cache under a
predictable name there (the frame-shard index, trajdata's scene pickles) or a part's ``results.pkl``
could have been put or changed by someone else: its offsets would select the wrong bytes as frames, and
its pickles would run their code. So every reader asks :func:`trusted` first; what fails it is ignored
(rebuilt, or reported as missing) with a log line. Caches in the system temp folder live under a
per-user folder (:func:`user_temp_dir`), created private.
"""

from __future__ import annotations

import logging
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger(__name__)

#: the mode bits that let the group or others change a file or a folder's entries
OTHERS_WRITE = stat.S_IWGRP | stat.S_IWOTH


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None  # no POSIX owners (Windows): nothing to check


def why_untrusted(path: Path) -> str | None:
    """Why ``path`` may not be read back (another owner, writable by group or others, a symbolic link),
    or None when it is this user's own. The link itself is checked, never what it points at."""
    uid = _uid()
    if uid is None:
        return None
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        return "a symbolic link"
    if st.st_uid != uid:
        return f"owned by uid {st.st_uid}, not this user ({uid})"
    if st.st_mode & OTHERS_WRITE:
        return f"writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def trusted(what: str, *paths: Path | Iterable[Path]) -> bool:
    """Whether every path (a cache entry, its folder, a part's files) is this user's own and writable by
    nobody else; a WARNING naming the first that is not, and ``what`` (the cache or part), otherwise. A
    path that does not exist is not trusted (and not logged: the caller builds it)."""
    flat: list[Path] = []
    for p in paths:
        flat.extend([Path(p)] if isinstance(p, str | os.PathLike) else [Path(q) for q in p])
    for p in flat:
        try:
            reason = why_untrusted(p)
        except OSError:
            return False
        if reason is not None:
            log.warning("%s %s is %s; ignoring it and building it afresh", what, p, reason)
            return False
    return True


def user_temp_dir(name: str) -> Path | None:
    """``<system temp>/e2e-scale-<uid>/<name>``: this user's cache folder there, created private (0700);
    None where the per-user folder exists and is not this user's own (someone made it first): no cache."""
    uid = _uid()
    base = Path(tempfile.gettempdir()) / (f"e2e-scale-{uid}" if uid is not None else "e2e-scale")
    try:
        base.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return None
    if not trusted("per-user cache folder", base):
        return None
    folder = base / name
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return None
    return folder if trusted("per-user cache folder", folder) else None
