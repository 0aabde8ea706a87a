"""`e2e-scale evaluate dataset=<rung>`: open-loop ADE, FDE and MR of a trained run (paper §5).

Evaluates the ``train`` artifact of the same config on make-splits' val and test sessions (every labelled
frame with 3 s of future), overall, per action type (lane keeping, lane change left/right/both, turning)
and per ODD class (road type, daylight, surface). ``metrics.json`` carries the rung's hours as the ladder
names them plus backbone, cameras and seed, and ``metrics.csv`` is the same in fit-laws' long format
(hours, achieved_hours, value, lo, hi, metric, scenario, backbone, cameras, seed, split): ``hours`` the
rung's nominal size, ``achieved_hours`` what it holds, ``lo``/``hi`` the bootstrap interval of the value
(``evaluate.interval``: blocks of one session resampled, :mod:`e2e_scale.training.intervals`), whose
replicates are in ``replicates.parquet`` for fit-laws to resample; ``trajectories.png`` draws predicted
against true paths on sample frames. ``baseline`` in metrics.json holds the same metrics of the
constant-velocity baseline (straight ahead at the current speed) on the same samples.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages._runner import FramesStage, run_on, task_overrides
from e2e_scale.stages.contract import RUN, Input, Reader, section
from e2e_scale.store import Artifact, BuildResult

log = logging.getLogger(__name__)


def trajectory_figure(
    images: list[np.ndarray], preds: np.ndarray, trues: np.ndarray, titles: list[str], path: Path
) -> None:
    """Front frame above a bird's-eye plot of predicted vs true waypoints, per sample."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(images)
    if n == 0:
        return
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n, 5), squeeze=False)
    for i in range(n):
        axes[0, i].imshow(images[i])
        axes[0, i].set_axis_off()
        axes[0, i].set_title(titles[i], fontsize=7)
        ax = axes[1, i]
        ax.plot(-trues[i][:, 1], trues[i][:, 0], "o-", ms=2, label="true")
        ax.plot(-preds[i][:, 1], preds[i][:, 0], "x-", ms=2, label="predicted")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("right [m]", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[1, 0].set_ylabel("forward [m]", fontsize=7)
    axes[1, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check_interval(iv: DictConfig) -> None:
    """One line for an interval setting the bootstrap cannot run with."""
    if not 0 < float(iv.level) < 1 or int(iv.replicates) < 1 or float(iv.block_s) < 0:
        raise UserError(
            "evaluate.interval: level must be in (0, 1), replicates >= 1 and block_s >= 0 "
            f"(got {iv.level}, {iv.replicates}, {iv.block_s})"
        )


def build(cfg: DictConfig, artifact: Artifact, out: Path, trained: Path) -> BuildResult:
    from e2e_scale.training import assess, loop, metrics, samples
    from e2e_scale.training.checkpoint import load_trained
    from e2e_scale.training.data import TrajectoryDataset
    from e2e_scale.training.precision import resolve_memory_format
    from e2e_scale.training.runtime import setup_runtime

    e = cfg.evaluate
    unknown = [s for s in e.splits if s not in ("val", "test")]
    if unknown or not e.splits:
        raise UserError(f"evaluate.splits={list(e.splits)}: choose from val, test")
    check_interval(e.interval)
    overrides = task_overrides()
    rt = setup_runtime(str(cfg.train.device), cfg.train.threads, int(cfg.train.workers))
    model, meta = load_trained(trained, rt.device)
    model.set_memory_format(resolve_memory_format(cfg)[0])  # the layout this machine runs fastest
    # the same config resolves the ladder and labels the train run was keyed by (and so trained on)
    ladder = registry.read("make-splits", cfg, overrides)
    labelled = registry.read("label", cfg, overrides)
    source = registry.read("validate", cfg, overrides).camera_source("evaluate", list(cfg.cameras.views))
    frame_source = registry.get("frame-cache")
    dense = registry.read("held-out-frames", cfg, overrides) if _dense(cfg) else None
    dense_frames = dense.frames() if dense is not None else None
    frames_of: dict[str, str] = {}  # where each split's frames came from
    results, baseline, excluded, rows_pred, rows_rep = {}, {}, {}, [], []
    iv = e.interval
    spec = assess.IntervalSpec(float(iv.level), int(iv.replicates), float(iv.block_s), int(iv.seed))
    fig_images, fig_pred, fig_true, fig_titles = [], [], [], []
    rng = np.random.default_rng(0)
    for split in e.splits:
        ids = ladder.held_out(split)["session_id"].tolist()
        # the held-out sessions' dense frames where the world rendered them (held-out-frames), else the log's
        on_dense = dense is not None and split in dense.splits
        if on_dense:  # only the split's sessions are read: the held-out share of the log
            sessions, ego, _log_frames = samples.read_log_tables(source, ids)
            s = samples.build_samples(
                ego, sessions, dense_frames, labelled.labels(ids), list(cfg.cameras.views), session_ids=ids
            )
        else:
            s = samples.build_chunked(  # a chunk of sessions at a time: memory does not grow with the log
                source,
                lambda c: labelled.labels(c, frames_only=True),
                list(cfg.cameras.views),
                session_ids=ids,
            )
        excluded[split] = {"samples": len(s), **s.excluded}
        frames_of[split] = "held-out-frames" if on_dense else "log"
        if not len(s):
            raise UserError(f"evaluate: no {split} sample after filtering ({s.excluded}); check the labels")
        inputs = (
            dense.open_frames(cfg, dense_frames, s.table)
            if on_dense
            else frame_source.open_frames(cfg, s.table, overrides)
        )
        ds = TrajectoryDataset(s, inputs, list(cfg.model.distance_bins_m))
        pred = loop.predict(model, ds, int(e.batch_size), rt.device, int(cfg.train.workers))
        frames_info = getattr(ds.frames, "info", None)  # where the frames came from (the last split's)
        got = assess.assess_split(split, pred, s.waypoints, s.table, float(e.miss_threshold_m), spec)
        results[split], baseline[split] = got.metrics, got.baseline
        err = got.displacement
        rows_rep.append(got.replicates)
        rows_pred.append(got.errors)
        excluded[split]["blocks"] = got.blocks
        if split == e.splits[-1]:
            pick = rng.choice(len(s), size=min(int(e.figure_samples), len(s)), replace=False)
            for i in sorted(pick):
                fig_images.append(ds.frames[i][0])
                fig_pred.append(pred[i])
                fig_true.append(s.waypoints[i])
                fig_titles.append(f"{s.table['action'].iloc[i]} FDE {err[i, -1]:.1f} m")
        log.info("%s: %s", split, got.describe())
    hours = float(meta["hours"])
    achieved = ladder.summary.get("hours", {}).get(meta["dataset"])
    doc = {
        **meta,
        "rung_hours": achieved,
        "miss_threshold_m": float(e.miss_threshold_m),
        "interval": {
            "level": spec.level,
            "replicates": spec.replicates,
            "block_s": spec.block_s,
            "seed": spec.seed,
            "unit": spec.unit,
        },
        "train_artifact": str(trained),
        "splits": results,
        "baseline": baseline,  # constant velocity: straight ahead at the current speed, same samples
        "excluded": excluded,
        "frames": frames_of,  # held-out-frames (dense, rendered after the split) or the log's own
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    run_meta = {
        "hours": hours,
        "achieved_hours": float(achieved) if achieved is not None else hours,
        "backbone": meta["backbone"],
        "cameras": meta["cameras"],
        "seed": meta["seed"],
    }
    pd.DataFrame(metrics.long_rows(results, run_meta)).to_csv(out / "metrics.csv", index=False)
    reps_all = pd.concat(rows_rep, ignore_index=True)
    reps_all.assign(**run_meta).to_parquet(out / "replicates.parquet", index=False)
    pd.concat(rows_pred, ignore_index=True).to_parquet(out / "errors.parquet", index=False)
    trajectory_figure(
        fig_images, np.array(fig_pred), np.array(fig_true), fig_titles, out / "trajectories.png"
    )
    summary = {
        **meta,
        **assess.headline(results, baseline, spec.level),
        **({"frames": frames_info} if frames_info else {}),
    }
    return BuildResult(counts={f"{sp}_samples": v["samples"] for sp, v in excluded.items()}, summary=summary)


def _dense(cfg: DictConfig) -> bool:
    """Whether val/test samples come from held-out-frames' dense rendering (a synthetic world)."""
    return registry.get("held-out-frames").enabled(cfg)


def run(cfg: DictConfig) -> Path:
    from e2e_scale.training.runtime import check_train_config

    check_train_config(cfg)
    check_interval(cfg.evaluate.interval)
    return run_on(cfg, "evaluate", "train", build)


class EvaluateReader(Reader):
    """Open-loop metrics of one run: fit-laws' long table and the full document (baseline included)."""

    def metrics(self) -> pd.DataFrame:
        """hours, value, metric, scenario, backbone, cameras, seed, split, n: one row per figure."""
        return pd.read_csv(self.path / "metrics.csv")

    def replicates(self) -> pd.DataFrame:
        """Bootstrap replicates of every metric: split, scenario, metric, replicate, value and the run's
        hours, achieved_hours, backbone, cameras, seed (empty for an artifact built before them)."""
        path = self.path / "replicates.parquet"
        return pd.read_parquet(path) if path.is_file() else pd.DataFrame()

    def errors(self) -> pd.DataFrame:
        """Per-sample errors: session_id, state_index, timestamp_s, action, split, ade, fde [m]."""
        return pd.read_parquet(self.path / "errors.parquet")

    def document(self) -> dict:
        """metrics.json: the run's hours, backbone, cameras, seed, per-split results and the baseline."""
        return json.loads((self.path / "metrics.json").read_text())


class Evaluate(FramesStage):
    name = "evaluate"
    help = "ADE, FDE and MR@2m per action type and ODD class on val and test"
    scope = RUN
    inputs = (Input("train"), Input("held-out-frames", when=_dense))
    reader = EvaluateReader
    # 3: metrics on val/test samples of the held-out sessions' dense frames (held-out-frames), each with its
    # bootstrap interval (lo, hi) and replicates, and the rung's achieved hours
    schema_version = 3

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        return registry.artifact_for("train", cfg).name, section(cfg.evaluate)

    def build_run(self, cfg: DictConfig) -> Path:
        return run(cfg)


STAGE = Evaluate()
