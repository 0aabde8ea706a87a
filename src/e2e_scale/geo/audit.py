"""Leakage audit: no H3 cell (optionally: no cell within ``buffer_rings``) is visited by two splits.

Recomputed from the session–cell incidences and the final split per session only: it does not trust the
cluster graph or the allocation that produced the assignment, so a bug in either is caught here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import h3
import numpy as np
import pandas as pd


@dataclass(frozen=True)
class AuditResult:
    passed: bool
    cells_checked: int
    shared_cells: int  # cells visited by sessions of two or more splits
    adjacent_pairs: int  # (with buffer_rings > 0) visited cell pairs within the buffer in different splits
    buffer_rings: int
    examples: list[dict] = field(default_factory=list)  # a few offending cells, for the report

    def as_dict(self) -> dict:
        return {
            "passed": self.passed,
            "cells_checked": self.cells_checked,
            "shared_cells": self.shared_cells,
            "adjacent_pairs": self.adjacent_pairs,
            "buffer_rings": self.buffer_rings,
            "examples": self.examples,
        }


def audit_leakage(
    cell: np.ndarray, split: np.ndarray, buffer_rings: int = 0, max_examples: int = 10
) -> AuditResult:
    """Check ``split`` (one per (session, cell) incidence) never differs for one cell (or for cells
    within the buffer); it takes nothing from the clustering, so it checks it independently."""
    pairs = pd.DataFrame(
        {"cell": np.asarray(cell, dtype=np.uint64), "split": np.asarray(split)}
    ).drop_duplicates()
    n_splits = pairs.groupby("cell", sort=True)["split"].nunique()
    shared = n_splits[n_splits > 1]
    bad_pairs = pairs[pairs["cell"].isin(shared.index[:max_examples])]
    examples = [
        {"cell": h3.int_to_str(int(c)), "splits": sorted(str(x) for x in g["split"])}
        for c, g in bad_pairs.groupby("cell", sort=True)
    ]
    adjacent = 0
    if buffer_rings > 0 and shared.empty:
        single = pairs.drop_duplicates("cell").set_index("cell")["split"].reindex(n_splits.index)
        index = pd.Index(n_splits.index.to_numpy(np.uint64))
        disk = h3.api.basic_int.grid_disk
        src, nbr = [], []
        for i, c in enumerate(index.to_numpy().tolist()):
            ring = disk(c, buffer_rings)
            src.extend([i] * len(ring))
            nbr.extend(ring)
        dst = index.get_indexer(np.asarray(nbr, dtype=np.uint64))
        src_arr = np.asarray(src)
        ok = dst >= 0
        split_arr = single.to_numpy()
        bad = ok.copy()
        bad[ok] = split_arr[src_arr[ok]] != split_arr[dst[ok]]
        adjacent = int(bad.sum()) // 2
        for i, j in list(zip(src_arr[bad], dst[bad], strict=True))[: 2 * max_examples : 2]:
            examples.append(
                {
                    "cell": h3.int_to_str(int(index[i])),
                    "neighbour": h3.int_to_str(int(index[j])),
                    "splits": [str(split_arr[i]), str(split_arr[j])],
                }
            )
    return AuditResult(
        passed=shared.empty and adjacent == 0,
        cells_checked=len(n_splits),
        shared_cells=len(shared),
        adjacent_pairs=adjacent,
        buffer_rings=buffer_rings,
        examples=examples,
    )
