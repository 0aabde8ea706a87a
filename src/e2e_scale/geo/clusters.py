"""Session clusters: connected components of the bipartite session–cell graph (paper §3.1).

Two sessions are in one cluster when a chain of shared H3 cells links them; clusters are therefore the
finest grouping that can be split across train/val/test without any cell being shared. The graph is a
sparse matrix with sessions and cells as nodes (cells relabelled to 0..n_cells-1 with a hash table,
``pd.factorize``, faster than sorting with ``np.unique``), and scipy's ``connected_components``
finds the components. ``buffer_rings`` > 0 also links visited cells within that many rings of each other,
so sessions that pass within a few cells of each other land in one cluster too.
"""

from __future__ import annotations

import h3
import numpy as np
import pandas as pd
from scipy import sparse
from scipy.sparse.csgraph import connected_components


def relabel(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense codes 0..n-1 for H3 ids (first-seen order) and the ids per code."""
    codes, uniques = pd.factorize(cells, sort=False)
    return codes.astype(np.int32 if len(uniques) < 2**31 else np.int64, copy=False), np.asarray(uniques)


def ring_links(cells: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of codes (a, b) of visited cells within ``rings`` grid steps of each other (a != b)."""
    if rings <= 0 or len(cells) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    index = pd.Index(cells)
    disk = h3.api.basic_int.grid_disk
    src, nbr = [], []
    for i, c in enumerate(cells.tolist()):
        ring = disk(c, rings)
        src.extend([i] * len(ring))
        nbr.extend(ring)
    dst = index.get_indexer(np.asarray(nbr, dtype=np.uint64))
    src_arr = np.asarray(src, dtype=np.int64)
    keep = (dst >= 0) & (dst != src_arr)
    return src_arr[keep], dst[keep].astype(np.int64)


def session_clusters(
    session: np.ndarray,
    cell_code: np.ndarray,
    n_sessions: int,
    n_cells: int,
    cell_links: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Cluster label per session (0..k-1, numbered by each cluster's first session).

    Nodes 0..n_sessions-1 are sessions, the rest are cells; edges are directed session -> cell (and cell ->
    cell for ring links), and weak connectivity equals connectivity of the undirected graph, so the
    matrix is never symmetrised.
    """
    rows = np.asarray(session, dtype=np.int64)
    cols = np.asarray(cell_code, dtype=np.int64) + n_sessions
    if cell_links is not None and len(cell_links[0]):
        rows = np.concatenate([rows, cell_links[0] + n_sessions])
        cols = np.concatenate([cols, cell_links[1] + n_sessions])
    n = n_sessions + n_cells
    idx_type = np.int32 if n < 2**31 and len(rows) < 2**31 else np.int64
    graph = sparse.csr_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows.astype(idx_type), cols.astype(idx_type))), shape=(n, n)
    )
    _, labels = connected_components(graph, directed=True, connection="weak")
    session_labels = labels[:n_sessions]
    # renumber by first appearance among sessions: independent of scipy's traversal order
    _, first = np.unique(session_labels, return_index=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    lookup = np.full(labels.max() + 1, -1, dtype=np.int64)
    lookup[np.unique(session_labels)] = rank
    return lookup[session_labels]


def session_clusters_networkx(session: np.ndarray, cell_code: np.ndarray, n_sessions: int) -> np.ndarray:
    """The same labels through networkx (reference implementation for tests and the benchmark)."""
    import networkx as nx

    graph = nx.Graph()
    graph.add_nodes_from(range(n_sessions))
    graph.add_edges_from(
        zip(np.asarray(session).tolist(), (np.asarray(cell_code) + n_sessions).tolist(), strict=True)
    )
    label = np.full(n_sessions, -1, dtype=np.int64)
    comps = [sorted(n for n in comp if n < n_sessions) for comp in nx.connected_components(graph)]
    comps = sorted((c for c in comps if c), key=lambda c: c[0])
    for k, comp in enumerate(comps):
        label[comp] = k
    return label
