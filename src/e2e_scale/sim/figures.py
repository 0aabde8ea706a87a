"""Figures of a closed-loop run: where the failures happened, and what the model saw and planned."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from e2e_scale.sim.loop import LoopResult
from e2e_scale.sim.scenarios import Instance, Scenario


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def failure_plot(
    scenarios: list[Scenario], insts: list[Instance], result: LoopResult, path: Path, around_m: float = 60.0
) -> None:
    """Top-down view per failure (up to 6 per scenario): the drivable area, the driven path around it."""
    plt = _plt()
    cols = []
    for sc_idx, sc in enumerate(scenarios):
        fails = [f for f in result.failures if insts[f.instance].scenario == sc_idx][:6]
        cols.append((sc, fails))
    n = max(1, max(len(f) for _s, f in cols) if cols else 1)
    rows = max(1, len(cols))
    fig, axes = plt.subplots(rows, n, figsize=(2.6 * n, 2.6 * rows), squeeze=False)
    for r, (sc, fails) in enumerate(cols):
        if not fails:
            ax = axes[r, 0]
            ax.text(0.5, 0.5, f"{sc.name}: no failure", ha="center", va="center", transform=ax.transAxes)
        for c, f in enumerate(fails):
            ax = axes[r, c]
            geom = sc.drivable.geometry
            box = _box(f.x, f.y, around_m)
            clip = geom.intersection(box)
            for poly in getattr(clip, "geoms", [clip]):
                if poly.is_empty or not hasattr(poly, "exterior"):
                    continue
                ax.fill(*poly.exterior.xy, color="0.85", lw=0)
                for hole in poly.interiors:
                    ax.fill(*hole.xy, color="white", lw=0)
            p = result.paths[f.instance]
            near = np.hypot(p[:, 0] - f.x, p[:, 1] - f.y) < around_m
            ax.plot(p[near, 0], p[near, 1], ".", ms=1.5, color="tab:blue")
            ax.plot([f.x], [f.y], "x", color="tab:red", ms=8)
            ax.set_xlim(f.x - around_m, f.x + around_m)
            ax.set_ylim(f.y - around_m, f.y + around_m)
            ax.set_aspect("equal")
            ax.set_title(f"{sc.name} #{f.instance} at {f.distance_m / 1000:.2f} km", fontsize=7)
            ax.tick_params(labelsize=5)
        for c in range(len(fails), n):
            if c or fails:
                axes[r, c].set_axis_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _box(x: float, y: float, h: float):
    import shapely

    return shapely.box(x - h, y - h, x + h, y + h)


def rollout_frames(result: LoopResult, scale: int = 3) -> list[np.ndarray]:
    """Each recorded step as one RGB image: the front camera above the predicted path seen from above."""
    import cv2

    out = []
    for image, pred, _pose in result.frames:
        h, w = image.shape[:2]
        big = cv2.resize(image, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        bev = np.full((w * scale, w * scale, 3), 255, np.uint8)
        span = max(40.0, float(np.abs(pred).max()) * 1.1)

        def px(p, bev=bev, span=span) -> tuple[int, int]:
            """Ego (x forward, y left) -> pixel (column, row), the ego at the bottom centre."""
            return (
                int(bev.shape[1] / 2 - p[1] / span * bev.shape[1]),
                int(bev.shape[0] - 1 - p[0] / span * (bev.shape[0] - 1)),
            )

        pts = np.array([px(p) for p in np.vstack([[0.0, 0.0], pred])], np.int32)
        cv2.polylines(bev, [pts], False, (220, 40, 40), 2)
        cv2.circle(bev, px((0.0, 0.0)), 4, (30, 30, 200), -1)
        out.append(np.vstack([big, bev]))
    return out


def write_rollout(result: LoopResult, path_gif: Path, path_png: Path, fps: float = 10.0) -> list[Path]:
    """An animated GIF (Pillow) and a strip of every 5th frame as PNG; returns the files written."""
    import cv2

    frames = rollout_frames(result)
    if not frames:
        return []
    written = []
    try:
        from PIL import Image

        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(path_gif, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
        written.append(path_gif)
    except ImportError:
        pass
    strip = np.hstack(frames[::5][:8])
    cv2.imwrite(str(path_png), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    written.append(path_png)
    return written
