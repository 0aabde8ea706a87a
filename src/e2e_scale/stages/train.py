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
import os
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf

from e2e_scale.config import to_container
from e2e_scale.errors import UserError
from e2e_scale.geo import ladder
from e2e_scale.logs import io
from e2e_scale.model.network import BACKBONES, ModelSpec, TrajectoryModel, parameter_counts
from e2e_scale.stages import frame_cache
from e2e_scale.stages._runner import task_overrides
from e2e_scale.stages.contract import RUN, Input, Reader, Stage, section
from e2e_scale.stages.registry import artifact_for
from e2e_scale.store import MANIFEST, Artifact, BuildResult, publish
from e2e_scale.training import loop, samples, schedule
from e2e_scale.training.data import TrajectoryDataset
from e2e_scale.training.inputs import train_image_size

log = logging.getLogger(__name__)

MODEL_FILE = "model.pt"
LABELS_FILE = "labels.parquet"


def model_spec(cfg: DictConfig) -> ModelSpec:
    """The network's shape from ``backbone=``, ``cameras=`` and the model section, checked."""
    if cfg.backbone.name not in BACKBONES:
        raise UserError(f"unknown backbone={cfg.backbone.name}; choose one of: {', '.join(BACKBONES)}")
    m = cfg.model
    spec = ModelSpec(
        backbone=str(cfg.backbone.name),
        cameras=tuple(cfg.cameras.views),
        token_dim=int(m.token_dim),
        heads=int(m.heads),
        planner_width=int(m.planner_width),
        planner_layers=int(m.planner_layers),
        distance_bins_m=tuple(float(b) for b in m.distance_bins_m),
        output_scale_m=float(m.output_scale_m),
        prior=str(m.prior),
        waypoint_dt_s=1.0 / samples.WAYPOINT_HZ,
    )
    spec.check()
    if list(spec.distance_bins_m) != sorted(spec.distance_bins_m):
        raise UserError(f"model.distance_bins_m={list(spec.distance_bins_m)} must be increasing")
    return spec


def check_config(cfg: DictConfig) -> list[float]:
    """Start-up checks of train/model/dataset; the ladder's sizes [h]."""
    model_spec(cfg)
    t = cfg.train
    if t.precision not in ("fp32", "bf16"):
        raise UserError(f"train.precision={t.precision}: choose fp32 or bf16")
    if t.batch_size < 1 or t.base_batch < 1 or t.base_lr <= 0 or t.base_epochs <= 0:
        raise UserError("train: need batch_size >= 1, base_batch >= 1, base_lr > 0 and base_epochs > 0")
    if t.checkpoint_every < 1 or t.log_every < 1 or t.workers < 0:
        raise UserError("train: need checkpoint_every >= 1, log_every >= 1 and workers >= 0")
    if t.device not in ("auto", "cpu", "cuda"):
        raise UserError(f"train.device={t.device}: choose auto, cpu or cuda")
    sizes = ladder.ladder_sizes(float(cfg.ladder.min_hours), float(cfg.ladder.max_hours))
    if not cfg.dataset.name:
        raise UserError(
            "train needs a rung of the ladder: add dataset=<name>, e.g. dataset=16h; sizes: "
            + ", ".join(ladder.rung_name(s) for s in sizes)
        )
    ladder.check_dataset(cfg.dataset.name, sizes)
    return sizes


def rung_hours(cfg: DictConfig, sizes: Sequence[float]) -> float:
    return float(next(s for s in sizes if ladder.rung_name(s) == str(cfg.dataset.name)))


def epochs(cfg: DictConfig, sizes: Sequence[float]) -> float:
    """The linearly decreasing schedule's epochs for this rung, from the composed ladder."""
    return schedule.linear_epochs(rung_hours(cfg, sizes), max(sizes), float(cfg.train.base_epochs))


@dataclass
class Runtime:
    device: torch.device
    rank: int
    world: int
    threads: int


def export_submitit_distributed_env() -> None:
    """In a submitit job of several tasks (``hydra.launcher.tasks_per_node``, one per GPU) and not under
    torchrun: the torch.distributed variables (RANK, WORLD_SIZE, MASTER_ADDR, ...) from SLURM's."""
    if "RANK" in os.environ or not os.environ.get("SUBMITIT_EXECUTOR"):
        return
    import submitit

    if submitit.JobEnvironment().num_tasks > 1:
        # keep CUDA_VISIBLE_DEVICES: each task picks cuda:LOCAL_RANK of the job's GPUs
        submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False)


def setup_runtime(cfg: DictConfig) -> Runtime:
    """Device, torch threads and, under torchrun or a submitit job of several tasks, the process group
    (gloo on CPU, NCCL on GPU)."""
    export_submitit_distributed_env()
    want = str(cfg.train.device)
    cuda = torch.cuda.is_available() and want != "cpu"
    if want == "cuda" and not torch.cuda.is_available():
        raise UserError("train.device=cuda but no CUDA device is visible; use train.device=cpu")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank = dist.get_rank() if world > 1 else 0
    device = torch.device(f"cuda:{local}" if cuda else "cpu")
    if cuda:
        torch.cuda.set_device(device)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    per_node = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    threads = cfg.train.threads or max(1, cores // per_node - int(cfg.train.workers))
    torch.set_num_threads(int(threads))
    return Runtime(device, rank, world, int(threads))


def load_labels(label_dir: Path) -> pd.DataFrame:
    """The label artifact's table (the contract in the label stage's docs)."""
    from e2e_scale.labeling.io import load_labels as _load

    return _load(label_dir / LABELS_FILE)


def log_tables(source: Path) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(sessions, ego states with the columns samples need, frames) of a log folder."""
    return (
        io.read_table(source, "sessions.parquet"),
        io.read_table(source, "ego_states.parquet", columns=samples.EGO_COLUMNS),
        io.read_table(source, "frames.parquet"),
    )


def sample_ids(table: pd.DataFrame):
    sid, idx = table["session_id"].to_numpy(), table["state_index"].to_numpy()
    return lambda rows: [f"{sid[i]}:{int(idx[i])}" for i in rows]


def prepare(cfg: DictConfig, overrides: Sequence[str]) -> tuple[samples.SampleSet, TrajectoryDataset]:
    """The rung's training samples and their Dataset (frames from the cache when it pays)."""
    ms_dir = artifact_for("make-splits", cfg, overrides).require()
    label_dir = artifact_for("label", cfg, overrides).require()
    segments = ladder.load_rung(ms_dir, str(cfg.dataset.name))
    source = frame_cache.log_source(cfg, overrides)
    sessions, ego, frames = log_tables(source)
    s = samples.build_samples(
        ego, sessions, frames, load_labels(label_dir), list(cfg.cameras.views), segments
    )
    log.info("rung %s: %d samples; left out %s", cfg.dataset.name, len(s), s.excluded)
    if not len(s):
        raise UserError(
            f"train: no training sample in rung {cfg.dataset.name} after filtering ({s.excluded}); "
            "check the label artifact (every frame unlabelled?) and the cameras= choice"
        )
    frames_src = frame_cache.open_frames(cfg, s.table, overrides)
    return s, TrajectoryDataset(s, frames_src, list(cfg.model.distance_bins_m))


def fit_settings(cfg: DictConfig, n_samples: int, sizes: Sequence[float], world: int) -> loop.FitSettings:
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
        micro_batch=None if t.micro_batch is None else int(t.micro_batch),
        checkpoint_every=int(t.checkpoint_every),
        log_every=int(t.log_every),
        workers=int(t.workers),
        prefetch=int(t.prefetch),
        precision=str(t.precision),
        augment=loop.Augment(**to_container(t.augment)),
        fault_at_step=None if t.fault_at_step is None else int(t.fault_at_step),
        step_delay_s=float(t.step_delay_s),
        progress=bool(t.progress),
    )


def work_dir(artifact: Artifact) -> Path:
    """Where a run's checkpoints live until it is published (stable across restarts and requeues)."""
    return artifact.path.parent / f".work-{artifact.path.name}"


def write_outputs(
    out: Path, model: TrajectoryModel, spec: ModelSpec, work: Path, meta: dict
) -> dict[str, float]:
    """model.pt, the step logs as JSONL and CSV, and a loss curve."""
    torch.save({"model": model.state_dict(), "spec": asdict(spec), "meta": meta}, out / MODEL_FILE)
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
    spec = model_spec(cfg)
    torch.manual_seed(int(cfg.train.seed))
    model = TrajectoryModel(spec)
    settings = fit_settings(cfg, len(s), sizes, rt.world)
    log.info(
        "training %s on %s: %d samples, %.4g epochs, %d steps of %d, lr %.3g, %s, %d thread(s), rank %d/%d",
        cfg.backbone.name,
        cfg.dataset.name,
        len(s),
        epochs(cfg, sizes),
        settings.total_steps,
        settings.batch_size,
        settings.lr,
        rt.device,
        rt.threads,
        rt.rank,
        rt.world,
    )
    result = loop.fit(model, dataset, settings, work, rt.device, sample_ids(s.table))
    return model, settings, result


def build(cfg: DictConfig, artifact: Artifact, out: Path, prepared, rt: Runtime, sizes) -> BuildResult:
    s, dataset = prepared
    work = work_dir(artifact)
    model, settings, result = train_model(cfg, s, dataset, work, rt, sizes)
    spec = model_spec(cfg)
    meta = {
        "dataset": str(cfg.dataset.name),
        "hours": rung_hours(cfg, sizes),
        "backbone": str(cfg.backbone.name),
        "cameras": len(cfg.cameras.views),
        "seed": int(cfg.train.seed),
    }
    losses = write_outputs(out, model.cpu(), spec, work, meta)
    counts = {"samples": len(s), **{f"excluded_{k}": v for k, v in s.excluded.items()}}
    summary = {
        **meta,
        "epochs": epochs(cfg, sizes),
        "total_steps": settings.total_steps,
        "batch_size": settings.batch_size,
        "lr": settings.lr,
        "precision": settings.precision,
        "world_size": rt.world,
        "resumed_from_step": result.resumed_from,
        "samples_per_s": round(result.samples_per_s, 2),
        "parameters": parameter_counts(model),
        **losses,
    }
    return BuildResult(counts=counts, summary=summary)


def run(cfg: DictConfig) -> Path:
    sizes = check_config(cfg)
    overrides = task_overrides()
    artifact = artifact_for("train", cfg, overrides)
    if artifact.complete and not cfg.force:
        log.info("train is up to date: %s (force=true retrains it)", artifact.path)
        return artifact.path
    rt = setup_runtime(cfg)
    work = work_dir(artifact)
    if cfg.force and rt.rank == 0:
        shutil.rmtree(work, ignore_errors=True)
    if rt.world > 1:
        dist.barrier()
    prepared = prepare(cfg, overrides)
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


def load_trained(path: Path, device: torch.device | str = "cpu") -> tuple[TrajectoryModel, dict]:
    """A published run's model (eval mode) and its metadata."""
    state = torch.load(Path(path) / MODEL_FILE, map_location=device, weights_only=False)
    spec = dict(state["spec"])
    for k in ("cameras", "distance_bins_m", "kin_scale"):
        spec[k] = tuple(spec[k])
    model = TrajectoryModel(ModelSpec(**spec))
    model.load_state_dict(state["model"])
    return model.eval(), state["meta"]


#: train settings that change how fast a run goes, not what it computes (kept out of its key)
TRAIN_RUNTIME_KEYS = (
    "checkpoint_every",
    "log_every",
    "workers",
    "prefetch",
    "threads",
    "device",
    "fault_at_step",
    "step_delay_s",
    "progress",
    "frame_cache",
    "frame_cache_max_gb",
    "cache_workers",
)


class TrainReader(Reader):
    """A trained run: its model (eval mode) with metadata, and the inputs it was trained on."""

    def model(self, device: torch.device | str = "cpu") -> tuple[TrajectoryModel, dict]:
        return load_trained(self.path, device)


class Train(Stage):
    name = "train"
    help = "train the trajectory model on one rung of the ladder"
    scope = RUN
    inputs = (Input("make-splits"), Input("label"))
    reader = TrainReader

    def identity(self, cfg: DictConfig) -> tuple[str, Any]:
        if not cfg.dataset.name:
            raise UserError(
                "train and evaluate need a rung of the ladder: add dataset=<name>, e.g. dataset=16h "
                "(names: configs/dataset/, sizes from ladder.min_hours to ladder.max_hours)"
            )
        subset = {
            "dataset": str(cfg.dataset.name),
            "backbone": str(cfg.backbone.name),
            "cameras": list(cfg.cameras.views),
            "model": to_container(cfg.model),
            "train": section(cfg.train, exclude=TRAIN_RUNTIME_KEYS),
            "size": train_image_size(cfg),
        }
        name = f"{cfg.run_name}-{cfg.dataset.name}-{cfg.backbone.name}-{cfg.cameras.name}-s{cfg.train.seed}"
        return name, subset

    def check(self, cfg: DictConfig) -> None:
        check_config(cfg)

    def run(self, cfg: DictConfig) -> Path:
        try:
            return run(cfg)
        finally:
            if dist.is_available() and dist.is_initialized() and cfg.stage == "train":
                dist.destroy_process_group()


STAGE = Train()
