"""Bootstrap intervals of open-loop metrics (ADE, FDE, MR) over the evaluation samples.

Frames of one session a few seconds apart are strongly correlated, so resampling single frames would
give intervals far too narrow. The unit resampled is a *block*: a contiguous stretch of ``block_s``
seconds of one session (``block_s = 0`` resamples frames one by one). Every replicate draws as many
blocks as there are, with replacement, as multinomial counts per block; a metric of a replicate is then a
ratio of count-weighted block sums, so B replicates over N samples cost one (B, G) @ (G,) product.

The draws depend only on the seed and on the sorted block labels, so two runs evaluated on the same
samples (the rungs of one ladder, the seeds of one rung) get the *same* replicate draws: replicate b of
every rung resamples the same blocks, which keeps the rungs paired when fit-laws resamples them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

#: metrics every replicate carries
METRICS = ("ade", "fde", "mr")


@dataclass(frozen=True)
class Resampling:
    """Block labels of N samples and (B, G) draw counts per block, shared by every subset of them."""

    codes: np.ndarray  # (N,) block index of each sample
    counts: np.ndarray  # (B, G) times each block is drawn in each replicate
    level: float

    @property
    def replicates(self) -> int:
        return int(self.counts.shape[0])


def block_labels(session_id: np.ndarray, time_s: np.ndarray, block_s: float) -> np.ndarray:
    """(N,) block codes, numbered in sorted (session, block start) order: the same samples always give
    the same codes. ``block_s <= 0`` makes every sample its own block."""
    n = len(session_id)
    if block_s <= 0:
        frame = pd.DataFrame({"s": np.asarray(session_id).astype(str), "t": np.asarray(time_s, float)})
        order = frame.sort_values(["s", "t"], kind="stable").index.to_numpy()
        codes = np.empty(n, np.int64)
        codes[order] = np.arange(n)
        return codes
    block = np.floor(np.asarray(time_s, float) / float(block_s)).astype(np.int64)
    keys = pd.MultiIndex.from_arrays([np.asarray(session_id).astype(str), block])
    uniq = keys.unique().sort_values()
    return np.asarray(uniq.get_indexer(keys), np.int64)


def draw_counts(n_blocks: int, replicates: int, seed: int) -> np.ndarray:
    """(B, G) multinomial counts: each replicate draws ``n_blocks`` blocks with replacement."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_blocks, size=(replicates, n_blocks))
    flat = (np.arange(replicates)[:, None] * n_blocks + idx).ravel()
    return np.bincount(flat, minlength=replicates * n_blocks).reshape(replicates, n_blocks).astype(float)


def resampling(
    session_id: np.ndarray, time_s: np.ndarray, block_s: float, replicates: int, level: float, seed: int
) -> Resampling:
    """The draws of one evaluation set (see the module docstring); seeded, so reproducible."""
    if not 0 < level < 1:
        raise ValueError(f"interval level {level} must be in (0, 1)")
    codes = block_labels(session_id, time_s, block_s)
    n_blocks = int(codes.max()) + 1 if codes.size else 0
    return Resampling(codes, draw_counts(max(n_blocks, 1), int(replicates), int(seed)), float(level))


def percentile(reps: np.ndarray, level: float) -> tuple[float, float]:
    """Percentile interval of replicate values (NaN replicates, where a subset drew nothing, dropped)."""
    r = np.asarray(reps, float)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(r, [a, 1.0 - a])
    return float(lo), float(hi)


def replicate_metrics(
    dist: np.ndarray, boot: Resampling, threshold_m: float, mask: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """(B,) replicate values of ADE, FDE and MR of the samples in ``mask`` (all by default).

    ``dist`` is the (N, T) displacement per waypoint. A replicate that drew no block holding a sample of
    the subset is NaN (small subsets, e.g. one lane change in one block).
    """
    dist = np.asarray(dist, float)
    per = {"ade": dist.mean(axis=1), "fde": dist[:, -1], "mr": (dist[:, -1] > threshold_m).astype(float)}
    return replicate_means(per, boot, mask)


def replicate_means(
    per_sample: Mapping[str, np.ndarray], boot: Resampling, mask: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """(B,) replicate means of each per-sample array in ``per_sample`` over the samples in ``mask``."""
    n = len(boot.codes)
    keep = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    codes = boot.codes[keep]
    G = boot.counts.shape[1]
    den = boot.counts @ np.bincount(codes, minlength=G).astype(float)
    out = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for k, v in per_sample.items():
            sums = np.bincount(codes, weights=np.asarray(v, float)[keep], minlength=G)
            out[k] = np.where(den > 0, boot.counts @ sums / den, np.nan)
    return out


def grouped_replicates(
    dist: np.ndarray, table: pd.DataFrame, boot: Resampling, threshold_m: float, scenarios: Mapping
) -> dict[str, dict[str, np.ndarray]]:
    """{scenario: {metric: (B,)}} for every scenario of ``scenarios`` (name -> actions) with samples."""
    action = table["action"].to_numpy()
    out = {}
    for name, acts in scenarios.items():
        mask = np.isin(action, acts)
        if mask.any():
            out[name] = replicate_metrics(dist, boot, threshold_m, mask)
    return out


def attach_intervals(split_metrics: dict, reps: Mapping[str, Mapping[str, np.ndarray]], level: float) -> dict:
    """``split_metrics`` (one split of ``metrics.grouped_metrics``) with ``<metric>_lo/_hi`` beside each
    metric of ``all`` and of every action scenario the replicates cover; returns it (edited in place)."""
    groups = {"all": split_metrics["all"], **split_metrics["by_action"]}
    for name, values in groups.items():
        if name not in reps:
            continue
        for k in METRICS:
            values[f"{k}_lo"], values[f"{k}_hi"] = percentile(reps[name][k], level)
    return split_metrics


def replicate_rows(split: str, reps: Mapping[str, Mapping[str, np.ndarray]]) -> pd.DataFrame:
    """Long table (split, scenario, metric, replicate, value) of one split's replicates, for fit-laws."""
    frames = [
        pd.DataFrame(
            {
                "split": split,
                "scenario": sc,
                "metric": k,
                "replicate": np.arange(len(v), dtype=np.int32),
                "value": np.asarray(v, np.float32),
            }
        )
        for sc, by_metric in reps.items()
        for k, v in by_metric.items()
    ]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
