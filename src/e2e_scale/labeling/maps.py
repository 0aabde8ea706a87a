"""A map file's lane graph, read once: cached on disk keyed by the file's content hash.

Parsing a trajdata map (pure-Python protobuf) and building its lane graph, KD-tree and polygons costs
seconds per map, paid again by every label run and every task that labels sessions of the map; the cached
graph loads in tens of milliseconds (``benchmarks/label.py`` measures both). The key is the SHA-256 of the
map file and :data:`GRAPH_VERSION`, so an edited map or a changed graph builder never reads a stale entry.

The map is read by the contract's one reader (``logs.maps.read_vector_map``: references to lanes absent
from a crop dropped and counted); the graph keeps which lanes lost a reference, so the labeler can say
where it cannot decide.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import tempfile
from pathlib import Path

from e2e_scale.labeling.graph import LaneGraph, lane_graph_from_vector_map

log = logging.getLogger(__name__)

GRAPH_VERSION = 3  # bump when the lane graph (imputation, topology) changes: old cache entries are ignored


def file_hash(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _trusted(entry: Path) -> bool:
    """Whether a cache entry may be unpickled: written by this user and writable by nobody else.

    The root can be a shared cluster folder; a pickle someone else could have written is not loaded.
    """
    from e2e_scale.owned import trusted

    return trusted("lane-graph cache", entry)


def read_lane_graph(path: Path, cache_dir: Path | None = None) -> LaneGraph:
    """The lane graph of a trajdata map file, from ``cache_dir`` when it holds it (None: no cache).

    A cache entry is written atomically (temporary file, then rename), so concurrent tasks never read half
    of one; an unreadable entry is rebuilt.
    """
    from e2e_scale.logs.maps import read_vector_map

    path = Path(path)
    entry = None
    if cache_dir is not None:
        entry = Path(cache_dir) / f"{file_hash(path)}-v{GRAPH_VERSION}.pkl"
        if entry.is_file() and _trusted(entry):
            try:
                with open(entry, "rb") as f:
                    graph = pickle.load(f)
                if isinstance(graph, LaneGraph):
                    return graph
            except Exception as err:  # a damaged entry: rebuilt below
                log.warning("lane-graph cache %s unreadable (%s); rebuilding it", entry, err)
    read = read_vector_map(path)
    graph = lane_graph_from_vector_map(read.vec_map, read.dropped)
    if entry is not None:
        entry.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=entry.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(graph, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, entry)
    return graph
