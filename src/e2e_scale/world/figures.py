"""Pictures of the synthetic world: the contact sheet (paper Figure 2) and the region maps."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection


def contact_sheet(images: list[tuple[str, np.ndarray]], path: Path, columns: int = 3) -> None:
    """Sample front frames with their ground-truth future trajectory, captioned with their ODD."""
    if not images:
        return
    rows = math.ceil(len(images) / columns)
    h, w = images[0][1].shape[:2]
    fig, axes = plt.subplots(
        rows, columns, figsize=(columns * w / 100 + 0.5, rows * (h / 100 + 0.35)), squeeze=False
    )
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (caption, image) in zip(axes.ravel(), images, strict=False):
        ax.imshow(image[:, :, ::-1])
        ax.set_title(caption, fontsize=7)
    fig.suptitle("Front camera with the ground-truth 3 s future trajectory", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def region_maps(
    regions: list[tuple[str, list[np.ndarray], list[np.ndarray]]], path: Path, columns: int = 6
) -> None:
    """Each region's lanes (grey) with its sessions' paths (colours) in the map frame [km]."""
    rows = math.ceil(len(regions) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(columns * 3.0, rows * 3.0), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (name, lanes, sessions) in zip(axes.ravel(), regions, strict=False):
        ax.add_collection(
            LineCollection([lane / 1000.0 for lane in lanes if len(lane) > 1], colors="0.75", linewidths=0.4)
        )
        colors = plt.cm.tab20(np.linspace(0, 1, max(1, len(sessions))))
        ax.add_collection(
            LineCollection([s / 1000.0 for s in sessions if len(s) > 1], colors=colors, linewidths=0.9)
        )
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{name} ({len(sessions)} sessions)", fontsize=8)
        ax.axis("on")
        ax.tick_params(labelsize=6)
    fig.suptitle("Regions of the synthetic world: lanes and sessions (map frame, km)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
