"""Where a model runs and with what shape: device, threads and process group, the model's spec from the
config and the start-up checks of the train section.

Shared by every consumer of a trained run (train, evaluate, closed-loop, the sweep job), so none of them
reaches into another stage's module for it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from omegaconf import DictConfig

from e2e_scale.errors import UserError
from e2e_scale.geo import ladder
from e2e_scale.model.network import BACKBONES, ModelSpec
from e2e_scale.training import samples
from e2e_scale.training.hardware import resolve_threads

PRECISIONS = ("fp32", "bf16", "auto")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class Runtime:
    """The process's device, its rank among ``world`` processes and its torch threads."""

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


def setup_runtime(device: str = "auto", threads: int | None = None, workers: int = 0) -> Runtime:
    """Device (``auto``: CUDA when visible), torch threads and, under torchrun or a submitit job of several
    tasks, the process group (gloo on CPU, NCCL on GPU)."""
    export_submitit_distributed_env()
    want = str(device)
    cuda = torch.cuda.is_available() and want != "cpu"
    if want == "cuda" and not torch.cuda.is_available():
        raise UserError("train.device=cuda but no CUDA device is visible; use train.device=cpu")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank = dist.get_rank() if world > 1 else 0
    dev = torch.device(f"cuda:{local}" if cuda else "cpu")
    if cuda:
        torch.cuda.set_device(dev)
    n = resolve_threads(threads, workers, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    torch.set_num_threads(n)
    return Runtime(dev, rank, world, n)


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


def check_train_config(cfg: DictConfig) -> list[float]:
    """Start-up checks of train/model/dataset; the ladder's sizes [h]."""
    model_spec(cfg)
    t = cfg.train
    if t.precision not in PRECISIONS:
        raise UserError(f"train.precision={t.precision}: choose {', '.join(PRECISIONS)}")
    if t.batch_size < 1 or t.base_batch < 1 or t.base_lr <= 0 or t.base_epochs <= 0:
        raise UserError("train: need batch_size >= 1, base_batch >= 1, base_lr > 0 and base_epochs > 0")
    if t.checkpoint_every < 1 or t.log_every < 1 or t.workers < 0:
        raise UserError("train: need checkpoint_every >= 1, log_every >= 1 and workers >= 0")
    if t.device not in DEVICES:
        raise UserError(f"train.device={t.device}: choose {', '.join(DEVICES)}")
    sizes = ladder.ladder_sizes(float(cfg.ladder.min_hours), float(cfg.ladder.max_hours))
    if not cfg.dataset.name:
        raise UserError(
            "train needs a rung of the ladder: add dataset=<name>, e.g. dataset=16h; sizes: "
            + ", ".join(ladder.rung_name(s) for s in sizes)
        )
    from e2e_scale.laws.curate import base_rung

    ladder.check_dataset(base_rung(cfg.dataset.name), sizes)  # a curated rung: the rung it matches
    return sizes
