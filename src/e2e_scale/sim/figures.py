"""Figures of a closed-loop run: where the failures happened, and what the model saw and planned."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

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
    """Each recorded step as one RGB image: the front camera above the predicted path seen from above
    (with the traffic around, grey boxes, when the backend has traffic)."""
    import cv2

    out = []
    for k, (image, pred, pose) in enumerate(result.frames):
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

        if k < len(result.frame_traffic):
            _draw_traffic(bev, result.frame_traffic[k], pose, px)
        pts = np.array([px(p) for p in np.vstack([[0.0, 0.0], pred])], np.int32)
        cv2.polylines(bev, [pts], False, (220, 40, 40), 2)
        cv2.circle(bev, px((0.0, 0.0)), 4, (30, 30, 200), -1)
        out.append(np.vstack([big, bev]))
    return out


def _draw_traffic(bev: np.ndarray, traffic: np.ndarray, pose: np.ndarray, px, size=(5.0, 2.0)) -> None:
    """Traffic boxes (centre x, y, heading in the map frame) into the ego-frame top-down panel."""
    import cv2

    from e2e_scale.sim.policies import to_ego

    if not len(traffic):
        return
    half_l, half_w = size[0] / 2, size[1] / 2
    local = np.array([[-half_l, -half_w], [half_l, -half_w], [half_l, half_w], [-half_l, half_w]])
    for x, y, h in traffic:
        c, s = np.cos(h), np.sin(h)
        corners = np.stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]], -1)
        ego = to_ego(corners[None], np.asarray(pose, dtype=float)[None])[0]
        cv2.fillPoly(bev, [np.array([px(p) for p in ego], np.int32)], (150, 150, 150))


def mp4_writer() -> tuple[object | None, str]:
    """imageio-ffmpeg's frame writer and "", or None and why not (the manifest carries that note)."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as err:
        return None, f"rollout.mp4 not written: no ffmpeg ({err}); pip install imageio-ffmpeg"
    return imageio_ffmpeg.write_frames, ""


def write_mp4(frames: list[np.ndarray], path: Path, fps: float) -> str:
    """H.264 MP4 of RGB frames (padded to even sizes); returns "" or the note why it was not written."""
    writer, note = mp4_writer()
    if writer is None:
        return note
    h, w = frames[0].shape[:2]
    H, W = h + h % 2, w + w % 2
    gen = writer(str(path), (W, H), fps=float(fps), codec="libx264", macro_block_size=1, quality=7)
    gen.send(None)
    for f in frames:
        pad = np.full((H, W, 3), 255, np.uint8)
        pad[:h, :w] = f
        gen.send(np.ascontiguousarray(pad))
    gen.close()
    return ""


def write_rollout(
    result: LoopResult, path_gif: Path, path_png: Path, fps: float = 10.0, path_mp4: Path | None = None
) -> tuple[list[Path], str]:
    """An animated GIF (Pillow), an MP4 (imageio-ffmpeg) and a strip of every 5th frame as PNG.

    Returns the files written and a note ("" or why the MP4 is missing).
    """
    import cv2

    frames = rollout_frames(result)
    if not frames:
        return [], "no rollout frames recorded"
    written, note = [], ""
    try:
        from PIL import Image

        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(path_gif, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
        written.append(path_gif)
    except ImportError:
        pass
    if path_mp4 is not None:
        note = write_mp4(frames, path_mp4, fps)
        if not note:
            written.append(path_mp4)
    strip = np.hstack(frames[::5][:8])
    cv2.imwrite(str(path_png), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    written.append(path_png)
    return written, note


def diagnosis_plot(
    offsets: pd.DataFrame,
    kappa_true: np.ndarray,
    kappa_pred: np.ndarray,
    sweep: pd.DataFrame,
    path: Path,
    bins_per_m: int = 12,
) -> None:
    """Three panels: offset towards the curve's inside against |curvature| (model and oracle), predicted
    against true path curvature on the oracle's frames, the oracle's lateral error against look-ahead."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    f = offsets.assign(
        k=offsets["kappa"].abs() * 1000, inside=offsets["offset_m"] * np.sign(offsets["kappa"])
    )
    edges = np.linspace(0, max(float(f["k"].quantile(0.99)), 1e-3), bins_per_m + 1)
    for name, g in f.groupby("policy"):
        b = np.clip(np.digitize(g["k"], edges) - 1, 0, len(edges) - 2)
        means = g.groupby(b)["inside"].agg(["mean", "size"])
        means = means[means["size"] >= 5]
        centre = (edges[means.index] + edges[means.index + 1]) / 2
        ax.plot(centre, means["mean"], "o-", ms=3, label=str(name))
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("|route curvature| [1/km]")
    ax.set_ylabel("mean offset towards the inside [m]\n(< 0: too straight, > 0: cuts)")
    ax.legend(fontsize=7)
    ax = axes[1]
    kt, kp = np.asarray(kappa_true) * 1000, np.asarray(kappa_pred) * 1000
    if len(kt):
        ax.plot(kt, kp, ".", ms=2, alpha=0.5)
        lim = max(np.abs(kt).max(), np.abs(kp).max(), 1e-3)
        ax.plot([-lim, lim], [-lim, lim], color="0.5", lw=0.8, label="predicted = true")
        slope = float((kp * kt).sum() / max((kt**2).sum(), 1e-12))
        ax.plot(
            [-lim, lim], [-lim * slope, lim * slope], color="tab:red", lw=1, label=f"fit: slope {slope:.2f}"
        )
        ax.legend(fontsize=7)
    ax.set_xlabel("true path curvature [1/km]")
    ax.set_ylabel("predicted path curvature [1/km]")
    ax.set_title("model on the oracle's frames (open loop)", fontsize=8)
    ax = axes[2]
    for factor, g in sweep.groupby("speed_factor"):
        ax.plot(g["lookahead_s"], g["p95_abs_offset_m"], "o-", ms=3, label=f"speed x{factor:g}")
    ax.set_xlabel("pure-pursuit look-ahead [s]")
    ax.set_ylabel("oracle: 95th pct |lateral offset| [m]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
