"""Figures of the split and the ladder: ODD mix against target, regions coloured by split, cluster sizes."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from e2e_scale.geo.odd import DIMENSIONS

SPLIT_COLORS = {"train": "tab:blue", "val": "tab:orange", "test": "tab:green"}


def odd_bars(report: pd.DataFrame, path: Path, title: str) -> None:
    """One panel per ODD dimension: share per category for every group (bars) and the target (black ticks).

    ``report`` has columns group, dimension, category, share, target.
    """
    groups = list(dict.fromkeys(report["group"]))
    fig, axes = plt.subplots(1, len(DIMENSIONS), figsize=(4.2 * len(DIMENSIONS), 3.4))
    width = 0.8 / max(1, len(groups))
    for ax, (dim, cats) in zip(axes, DIMENSIONS.items(), strict=True):
        sub = report[report["dimension"] == dim]
        x = np.arange(len(cats))
        for i, g in enumerate(groups):
            s = sub[sub["group"] == g].set_index("category").reindex(list(cats))
            ax.bar(
                x + (i - (len(groups) - 1) / 2) * width, s["share"], width, color=SPLIT_COLORS.get(g), label=g
            )
        t = sub.drop_duplicates("category").set_index("category").reindex(list(cats))["target"]
        ax.scatter(x, t, marker="_", s=600, color="black", zorder=3, label="target")
        ax.set_xticks(x, cats, fontsize=8 if len(cats) < 6 else 6, rotation=0 if len(cats) < 6 else 60)
        ax.set_title(dim, fontsize=9)
        ax.set_ylabel("share of hours")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def split_map(fixes: pd.DataFrame, path: Path, columns: int = 6) -> None:
    """Each region's fixes (lon/lat, degrees) coloured by split. ``fixes``: region, lat, lon, split."""
    regions = sorted(fixes["region"].unique())
    rows = max(1, math.ceil(len(regions) / columns))
    cols = min(columns, max(1, len(regions)))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 3.0, rows * 3.0), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, region in zip(axes.ravel(), regions, strict=False):
        sub = fixes[fixes["region"] == region]
        for split, color in SPLIT_COLORS.items():
            s = sub[sub["split"] == split]
            ax.scatter(s["lon"], s["lat"], s=0.5, color=color, label=split, rasterized=True)
        ax.set_aspect(1.0 / max(0.05, math.cos(math.radians(float(sub["lat"].mean())))))
        counts = sub.drop_duplicates("session_id")["split"].value_counts()
        ax.set_title(f"{region} " + " ".join(f"{k[0]}{v}" for k, v in counts.items()), fontsize=7)
        ax.axis("on")
        ax.tick_params(labelsize=5)
    handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=s) for s, c in SPLIT_COLORS.items()]
    fig.legend(handles=handles, loc="upper right", fontsize=8)
    fig.suptitle("Regions coloured by split (lon/lat, deg; title: sessions per split)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def cluster_histogram(hours: np.ndarray, path: Path) -> None:
    """Histogram of cluster sizes [h] on log bins, with the largest cluster marked."""
    fig, ax = plt.subplots(figsize=(5, 3.4))
    positive = hours[hours > 0]
    bins: np.ndarray | int = 10
    if len(positive):
        lo, hi = np.log10(positive.min()), np.log10(positive.max())
        pad = 0.5 if hi - lo < 1e-6 else 1e-9  # clusters all of one size: a decade around it
        bins = np.logspace(lo - pad, hi + pad, 30)
    counts, _, _ = ax.hist(positive, bins=bins, color="0.4")
    ax.set_xscale("log")
    if np.any(counts > 0):  # a log axis needs a positive count
        ax.set_yscale("log")
    if len(positive):
        ax.axvline(positive.max(), color="tab:red", lw=1, label=f"largest: {positive.max():.3g} h")
        ax.legend(fontsize=8)
    ax.set_xlabel("cluster size [h]")
    ax.set_ylabel("clusters")
    ax.set_title(f"{len(hours)} session clusters", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def ladder_odd(table: pd.DataFrame, targets: dict[str, dict[str, float]], path: Path) -> None:
    """ODD share per category against rung size (log2 axis), targets dashed. ``table``: hours + columns."""
    fig, axes = plt.subplots(1, len(DIMENSIONS), figsize=(4.2 * len(DIMENSIONS), 3.4))
    for ax, (dim, cats) in zip(axes, DIMENSIONS.items(), strict=True):
        for i, c in enumerate(cats):
            color = plt.cm.tab20(i % 20)
            ax.plot(table["nominal_hours"], table[f"{dim}:{c}"], marker="o", color=color, label=c)
            ax.axhline(targets[dim].get(c, 0.0), color=color, ls="--", lw=0.8)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("training split [h]")
        ax.set_ylabel("share of hours")
        ax.set_title(dim, fontsize=9)
        ax.legend(fontsize=7 if len(cats) < 6 else 5, ncol=1 if len(cats) < 6 else 2)
    fig.suptitle("ODD mix of every rung (dashed: target)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
