"""`e2e-scale train dataset=<rung>`: the paper's trajectory model on one rung of the ladder (§4).

Reads the rung's segments from make-splits, the action labels from label (``labels.parquet`` via
``e2e_scale.labeling.io.load_labels``) and the frames and ego states from the log folder validate checked.
The epoch count comes from the ladder (``m (1 + ℓ - k)``), the LR from the effective batch. Checkpoints go
to ``<root>/train/.work-<name>-<key>/`` every ``train.checkpoint_every`` steps, so starting the same
command again (a SLURM requeue, a laptop that slept) resumes from the last one; the finished run publishes
``model.pt``, ``steps.jsonl``/``steps.csv`` and a loss curve. Under ``torchrun --nproc_per_node=N`` the
run is DDP (gloo on CPU, NCCL on GPU); only rank 0 writes.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from omegaconf import DictConfig, OmegaConf

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.stages import registry
from e2e_scale.stages._runner import refuse_pose_only, task_overrides
from e2e_scale.stages.contract import RUN, Input, Reader, Stage, section
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import MANIFEST, Artifact, BuildResult, publish

if TYPE_CHECKING:
    import torch

    from e2e_scale.model.network import TrajectoryModel
    from e2e_scale.training import loop, samples
    from e2e_scale.training.data import TrajectoryDataset
    from e2e_scale.training.runtime import Runtime

log = logging.getLogger(__name__)


def rung_hours(cfg: DictConfig, sizes: Sequence[float]) -> float:
    """The rung's nominal hours; a curated rung (``4h-turning``) has those of the rung it matches, so it
    trains with the same schedule."""
    from e2e_scale.geo import ladder
    from e2e_scale.laws.curate import base_rung

    name = base_rung(str(cfg.dataset.name))
    return float(next(s for s in sizes if ladder.rung_name(s) == name))


def epochs(cfg: DictConfig, sizes: Sequence[float]) -> float:
    """The linearly decreasing schedule's epochs for this rung, from the composed ladder, at least
    ``train.min_epochs`` (0: the paper's schedule alone)."""
    from e2e_scale.training import schedule

    scheduled = schedule.linear_epochs(rung_hours(cfg, sizes), max(sizes), float(cfg.train.base_epochs))
    return max(scheduled, float(cfg.train.min_epochs))


def sample_ids(table: pd.DataFrame):
    sid, idx = table["session_id"].to_numpy(), table["state_index"].to_numpy()
    return lambda rows: [f"{sid[i]}:{int(idx[i])}" for i in rows]


def prepare(
    cfg: DictConfig, overrides: Sequence[str], spill: Path | None = None
) -> tuple[samples.SampleSet, TrajectoryDataset]:
    """The rung's training samples and their Dataset (frames from the cache when it pays), built a chunk
    of sessions at a time; with ``spill`` (a folder of this process) the waypoints are memory-mapped."""
    from e2e_scale.training import samples
    from e2e_scale.training.data import TrajectoryDataset

    segments = registry.read("make-splits", cfg, overrides).rung(str(cfg.dataset.name))
    labelled = registry.read("label", cfg, overrides)
    source = registry.read("validate", cfg, overrides).camera_source("train", list(cfg.cameras.views))
    s = samples.build_chunked(
        source,
        lambda ids: labelled.labels(ids, frames_only=True),
        list(cfg.cameras.views),
        segments,
        spill=spill,
    )
    log.info("rung %s: %d samples; left out %s", cfg.dataset.name, len(s), s.excluded)
    if not len(s):
        raise UserError(
            f"train: no training sample in rung {cfg.dataset.name} after filtering ({s.excluded}); "
            "check the label artifact (every frame unlabelled?) and the cameras= choice"
        )
    frames_src = registry.get("frame-cache").open_frames(cfg, s.table, overrides)
    return s, TrajectoryDataset(s, frames_src, list(cfg.model.distance_bins_m))


def fit_settings(cfg: DictConfig, n_samples: int, sizes: Sequence[float], world: int) -> loop.FitSettings:
    from e2e_scale.training import loop, schedule
    from e2e_scale.training.precision import resolve_precision

    t = cfg.train
    if t.batch_size % world:
        raise UserError(f"train.batch_size={t.batch_size} must be divisible by the {world} processes")
    n_epochs = epochs(cfg, sizes)
    total = math.ceil(n_epochs * schedule.steps_per_epoch(n_samples, int(t.batch_size)))
    total = max(total, int(t.min_steps))
    if t.max_steps is not None:
        total = min(total, int(t.max_steps))
    return loop.FitSettings(
        batch_size=int(t.batch_size),
        total_steps=total,
        lr=schedule.scaled_lr(int(t.batch_size), float(t.base_lr), int(t.base_batch)),
        seed=int(t.seed),
        warmup_steps=int(t.warmup_steps),
        micro_batch=None if t.micro_batch is None else int(t.micro_batch),
        checkpoint_every=int(t.checkpoint_every),
        log_every=int(t.log_every),
        workers=int(t.workers),
        prefetch=int(t.prefetch),
        precision=resolve_precision(cfg)[0],
        augment=loop.Augment(**to_container(t.augment)),
        fault_at_step=None if t.fault_at_step is None else int(t.fault_at_step),
        step_delay_s=float(t.step_delay_s),
        progress=bool(t.progress),
    )


def work_dir(artifact: Artifact) -> Path:
    """Where a run's checkpoints live until it is published (stable across restarts and requeues)."""
    return artifact.path.parent / f".work-{artifact.path.name}"


def write_outputs(out: Path, model: TrajectoryModel, work: Path, meta: dict) -> dict[str, float]:
    """model.pt, the step logs as JSONL and CSV, and a loss curve."""
    from e2e_scale.training import loop
    from e2e_scale.training.checkpoint import MODEL_FILE, save_model

    save_model(out / MODEL_FILE, model, meta)
    steps_jsonl = work / loop.STEP_LOG
    shutil.copy2(steps_jsonl, out / loop.STEP_LOG)
    steps = pd.read_json(steps_jsonl, lines=True)
    steps.to_csv(out / "steps.csv", index=False)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps["step"], steps["loss"], lw=0.8)
    ax.set(xlabel="step", ylabel="L1 loss [m]", yscale="log", title=f"train {meta['dataset']}")
    ax2 = ax.twinx()
    ax2.plot(steps["step"], steps["lr"], color="tab:orange", lw=0.8)
    ax2.set_ylabel("learning rate")
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=120)
    plt.close(fig)
    return {"first_loss": float(steps["loss"].iloc[0]), "last_loss": float(steps["loss"].iloc[-1])}


def train_model(
    cfg: DictConfig,
    s: samples.SampleSet,
    dataset: TrajectoryDataset,
    work: Path,
    rt: Runtime,
    sizes: Sequence[float],
) -> tuple[TrajectoryModel, loop.FitSettings, loop.FitResult]:
    import torch

    from e2e_scale.model.network import TrajectoryModel
    from e2e_scale.training import loop
    from e2e_scale.training.precision import resolve_memory_format
    from e2e_scale.training.runtime import model_spec

    spec = model_spec(cfg)
    torch.manual_seed(int(cfg.train.seed))
    layout = resolve_memory_format(cfg)[0]
    model = TrajectoryModel(spec).set_memory_format(layout)
    settings = fit_settings(cfg, len(s), sizes, rt.world)
    log.info(
        "training %s on %s: %d samples, %.4g epochs, %d steps of %d, lr %.3g, %s, %s, %d thread(s), "
        "rank %d/%d",
        cfg.backbone.name,
        cfg.dataset.name,
        len(s),
        epochs(cfg, sizes),
        settings.total_steps,
        settings.batch_size,
        settings.lr,
        rt.device,
        layout,
        rt.threads,
        rt.rank,
        rt.world,
    )
    result = loop.fit(model, dataset, settings, work, rt.device, sample_ids(s.table))
    return model, settings, result


def build(cfg: DictConfig, artifact: Artifact, out: Path, prepared, rt: Runtime, sizes) -> BuildResult:
    from e2e_scale.model.network import parameter_counts
    from e2e_scale.training.precision import resolve_memory_format, resolve_precision

    s, dataset = prepared
    work = work_dir(artifact)
    model, settings, result = train_model(cfg, s, dataset, work, rt, sizes)
    meta = {
        "dataset": str(cfg.dataset.name),
        "hours": rung_hours(cfg, sizes),
        "backbone": str(cfg.backbone.name),
        "cameras": len(cfg.cameras.views),
        "seed": int(cfg.train.seed),
    }
    losses = write_outputs(out, model.cpu(), work, meta)
    counts = {"samples": len(s), **{f"excluded_{k}": v for k, v in s.excluded.items()}}
    summary = {
        **meta,
        "epochs": epochs(cfg, sizes),
        "total_steps": settings.total_steps,
        "batch_size": settings.batch_size,
        "lr": settings.lr,
        "precision": settings.precision,
        **({"precision_probe": probe} if (probe := resolve_precision(cfg)[1]) else {}),
        "memory_format": resolve_memory_format(cfg)[0],
        **({"frames": frames} if (frames := getattr(dataset.frames, "info", None)) else {}),
        "world_size": rt.world,
        "resumed_from_step": result.resumed_from,
        "samples_per_s": round(result.samples_per_s, 2),
        "parameters": parameter_counts(model),
        **losses,
    }
    return BuildResult(counts=counts, summary=summary)


def run(cfg: DictConfig) -> Path:
    import torch.distributed as dist

    from e2e_scale.training.runtime import check_train_config, setup_runtime

    sizes = check_train_config(cfg)
    overrides = task_overrides()
    artifact = artifact_for("train", cfg, overrides)
    if artifact.complete and not cfg.force:
        log.info("train is up to date: %s (force=true retrains it)", artifact.path)
        return artifact.path
    rt = setup_runtime(str(cfg.train.device), cfg.train.threads, int(cfg.train.workers))
    work = work_dir(artifact)
    if cfg.force and rt.rank == 0:
        shutil.rmtree(work, ignore_errors=True)
    if rt.world > 1:
        dist.barrier()
    prepared = prepare(cfg, overrides, spill=work / f"samples-rank{rt.rank}")
    if rt.rank == 0:
        resolved = OmegaConf.to_yaml(cfg, resolve=True)
        path = publish(
            artifact,
            resolved,
            lambda tmp: build(cfg, artifact, tmp, prepared, rt, sizes),
            force=bool(cfg.force),
        )
    else:
        train_model(cfg, *prepared, work, rt, sizes)
        path = artifact.path
    if rt.world > 1:
        dist.barrier()
    if rt.rank == 0:
        shutil.rmtree(work, ignore_errors=True)
        summary = json.loads((path / MANIFEST).read_text())["summary"]
        log.info(
            "train: %d steps, loss %.4g -> %.4g, %.1f samples/s -> %s",
            summary["total_steps"],
            summary["first_loss"],
            summary["last_loss"],
            summary["samples_per_s"],
            path,
        )
    return path


#: train settings that change how fast a run goes, not what it computes (kept out of its key)
TRAIN_RUNTIME_KEYS = (
    "checkpoint_every",
    "memory_format",
    "log_every",
    "workers",
    "prefetch",
    "threads",
    "device",
    "fault_at_step",
    "step_delay_s",
    "progress",
    "frame_cache",
    "frame_cache_budget_gb",
    "decode",
    "cache_workers",
)


class TrainReader(Reader):
    """A trained run: its model (eval mode) with metadata, and the inputs it was trained on."""

    def model(self, device: torch.device | str = "cpu") -> tuple[TrajectoryModel, dict]:
        from e2e_scale.training.checkpoint import load_trained

        return load_trained(self.path, device)

    def steps(self) -> pd.DataFrame:
        """The step log (step, epoch, loss, lr, samples/s, time), one row per logged optimiser step."""
        return pd.read_csv(self.path / "steps.csv")


class Train(Stage):
    name = "train"
    help = "train the trajectory model on one rung of the ladder"
    scope = RUN
    inputs = (Input("make-splits"), Input("label"))
    reader = TrainReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        from e2e_scale.training.inputs import train_image_size
        from e2e_scale.training.precision import resolve_precision

        if not cfg.dataset.name:
            raise UserError(
                "train and evaluate need a rung of the ladder: add dataset=<name>, e.g. dataset=16h "
                "(names: configs/dataset/, sizes from ladder.min_hours to ladder.max_hours)"
            )
        train = section(cfg.train, exclude=TRAIN_RUNTIME_KEYS)
        # auto: the probed fp32/bf16 of this machine, never "auto" (the probe is cached under the root)
        train["precision"] = resolve_precision(cfg)[0]
        # no warm-up, no epoch floor (the paper's schedule) leaves the keys out: such a run's key is the
        # key of the same run without these settings
        for key in ("warmup_steps", "min_epochs"):
            if not train.get(key):
                train.pop(key, None)
        subset = {
            "dataset": str(cfg.dataset.name),
            "backbone": str(cfg.backbone.name),
            "cameras": list(cfg.cameras.views),
            "model": to_container(cfg.model),
            "train": train,
            "size": train_image_size(cfg),
        }
        name = f"{cfg.run_name}-{cfg.dataset.name}-{cfg.backbone.name}-{cfg.cameras.name}-s{cfg.train.seed}"
        return name, subset

    def check(self, cfg: DictConfig) -> None:
        from e2e_scale.training.runtime import check_train_config

        check_train_config(cfg)
        refuse_pose_only(self.name, cfg)

    def run(self, cfg: DictConfig) -> Path:
        import torch.distributed as dist

        self.check(cfg)
        try:
            return run(cfg)
        finally:
            if dist.is_available() and dist.is_initialized() and cfg.stage == "train":
                dist.destroy_process_group()


STAGE = Train()
