"""The training loop: Adam, cosine to 0, checkpoints that resume exactly, DDP, step logs.

Resume is exact because nothing the loop does depends on hidden state that is not checkpointed: the batch
order is a function of (seed, epoch), augmentation draws from a generator seeded by (seed, step), and the
checkpoint holds model, optimiser, scheduler, step and the RNG states. A checkpoint is written to a temp
file and renamed into place, so a kill at any instant leaves the previous one intact.
"""

from __future__ import annotations

import json
import logging
import math
import os
import random
import signal
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from e2e_scale.errors import UserError
from e2e_scale.training.checkpoint import load_resume
from e2e_scale.training.data import ResumableBatchSampler, TrajectoryDataset
from e2e_scale.training.decode import batch_decoder, collate
from e2e_scale.training.schedule import cosine_factor

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
STEP_LOG = "steps.jsonl"


@dataclass
class Augment:
    """Photometric augmentation on [0, 1] images (paper §6: to narrow the real-to-sim gap)."""

    enabled: bool = False
    brightness: float = 0.2  # factor drawn from [1 - b, 1 + b]
    contrast: float = 0.2
    saturation: float = 0.2
    blur_probability: float = 0.2
    blur_sigma: float = 1.0  # [px]


@dataclass
class FitSettings:
    """What the loop needs besides the model and data (see configs/section/train.yaml)."""

    batch_size: int  # effective (global) batch [samples]
    total_steps: int
    lr: float
    seed: int = 0
    warmup_steps: int = 0  # linear learning-rate ramp under the cosine [steps]; 0: the paper's (none)
    micro_batch: int | None = None  # forward/backward chunk per process [samples]; None: whole share
    checkpoint_every: int = 100  # [steps]
    log_every: int = 1  # [steps]
    workers: int = 0
    prefetch: int = 2
    precision: str = "fp32"  # fp32 | bf16
    augment: Augment = field(default_factory=Augment)
    fault_at_step: int | None = None  # testing: SIGKILL this process when this step begins
    step_delay_s: float = 0.0  # testing: sleep before each step, so a run can be caught mid-way [s]
    progress: bool = True


@dataclass
class FitResult:
    steps: int
    resumed_from: int
    final_loss: float
    samples_per_s: float
    seconds: float


def dist_info() -> tuple[int, int]:
    """(rank, world size), (0, 1) outside torchrun."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def loss_fn(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample L1 over waypoints and coordinates [m]."""
    return (pred - target).abs().mean(dim=(1, 2))


def augment_batch(images: torch.Tensor, aug: Augment, gen: torch.Generator) -> torch.Tensor:
    """Colour jitter (brightness, contrast, saturation) and occasional Gaussian blur per sample."""
    b = images.shape[0]
    shape = (b,) + (1,) * (images.dim() - 1)

    def factor(width: float) -> torch.Tensor:
        return (1 + (torch.rand(b, generator=gen) * 2 - 1) * width).view(shape).to(images)

    x = images * factor(aug.brightness)
    mean = x.mean(dim=(-3, -2, -1), keepdim=True)
    x = (x - mean) * factor(aug.contrast) + mean
    gray = (x * torch.tensor([0.299, 0.587, 0.114], device=x.device).view(3, 1, 1)).sum(-3, keepdim=True)
    x = (x - gray) * factor(aug.saturation) + gray
    blur = (torch.rand(b, generator=gen) < aug.blur_probability).to(images.device)
    if blur.any() and aug.blur_sigma > 0:
        from torchvision.transforms.functional import gaussian_blur

        k = 2 * math.ceil(2 * aug.blur_sigma) + 1
        flat = x[blur].flatten(0, -4)
        x[blur] = gaussian_blur(flat, [k, k], [aug.blur_sigma] * 2).view_as(x[blur])
    return x.clamp_(0, 1)


def rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def save_checkpoint(path: Path, payload: dict) -> None:
    """torch.save into a temp file, fsync, rename: the old checkpoint survives any kill."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("wb") as fh:
        torch.save(payload, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def make_optimizer(model: nn.Module, lr: float, total_steps: int, warmup_steps: int = 0):
    """Adam without weight decay and a per-step cosine schedule that reaches 0 after ``total_steps``
    (ramped up over ``warmup_steps``, see ``cosine_factor``).

    The fused kernel: on a CPU the default per-tensor loop costs ~50 ms a step for ResNet-18 (a third of a
    demo step), the fused one ~9 ms."""
    params = list(model.parameters())
    fused = all(p.dtype == torch.float32 and p.device.type in ("cpu", "cuda") for p in params)
    opt = torch.optim.Adam(params, lr=lr, weight_decay=0.0, fused=fused or None)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: cosine_factor(s, total_steps, warmup_steps))
    return opt, sched


def _truncate_log(path: Path, before_step: int) -> None:
    """Drop step rows at or after ``before_step`` (progress lost with the process that wrote them)."""
    if not path.is_file():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] < before_step]
    path.write_text("".join(f"{ln}\n" for ln in keep))


def tensorboard_writer(folder: Path):
    """A TensorBoard writer when the tensorboard package is installed; the JSONL/CSV logs are always kept."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(log_dir=str(folder))


class NonFiniteLossError(ArithmeticError):
    """A step's loss was NaN or infinite; raised before the optimiser step, so the weights are untouched."""

    def __init__(self, value: float) -> None:
        super().__init__(value)
        self.value = value


def autocast(device: torch.device, precision: str):
    """bf16 autocast for ``precision="bf16"``, else nothing (fp32)."""
    return torch.autocast(device.type, dtype=torch.bfloat16) if precision == "bf16" else nullcontext()


@dataclass
class StepFunction:
    """One optimiser step of the loop on a collated batch: uint8 -> [0, 1], augmentation, forward and
    backward in micro-batches (DDP syncs on the last), loss average over processes, Adam and the schedule.

    ``fit`` runs exactly this, so a benchmark or a probe that calls it on batches in memory times the
    loop's own step without its data loading."""

    net: nn.Module
    opt: torch.optim.Optimizer
    sched: Any
    device: torch.device
    share: int  # samples per process and step
    micro: int  # forward/backward chunk [samples]
    world: int = 1
    precision: str = "fp32"
    augment: Augment = field(default_factory=Augment)
    seed: int = 0
    rank: int = 0

    def __call__(self, batch: dict, step: int) -> float:
        """The mean loss over the global batch; NonFiniteLossError (before stepping) if it is not finite."""
        device, share = self.device, self.share
        images = batch["images"].to(device, non_blocking=True).float().div_(255.0)
        if self.augment.enabled:
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + step * 7919 + self.rank)
            images = augment_batch(images, self.augment, gen)
        action = batch["action"].to(device, non_blocking=True)
        kin = batch["kin"].to(device, non_blocking=True)
        target = batch["target"].to(device, non_blocking=True)
        self.opt.zero_grad(set_to_none=True)
        total = torch.zeros((), device=device)
        for lo in range(0, share, self.micro):
            hi = min(lo + self.micro, share)
            sync = hi >= share or self.world == 1
            ctx = nullcontext() if sync or self.world == 1 else self.net.no_sync()
            with ctx, autocast(device, self.precision):
                pred = self.net(images[lo:hi], action[lo:hi], kin[lo:hi])
                loss = loss_fn(pred.float(), target[lo:hi]).sum() / share
            loss.backward()
            total += loss.detach()
        if self.world > 1:
            dist.all_reduce(total)
            total /= self.world
        value = float(total)
        if not math.isfinite(value):
            raise NonFiniteLossError(value)
        self.opt.step()
        self.sched.step()
        return value


def make_step(
    net: nn.Module, opt, sched, s: FitSettings, device: torch.device, rank: int = 0, world: int = 1
) -> StepFunction:
    """The loop's step for these settings (the per-process share of the batch, its micro-batches)."""
    share = s.batch_size // world
    return StepFunction(
        net=net,
        opt=opt,
        sched=sched,
        device=torch.device(device),
        share=share,
        micro=min(s.micro_batch or share, share),
        world=world,
        precision=s.precision,
        augment=s.augment,
        seed=s.seed,
        rank=rank,
    )


def fit(
    model: nn.Module,
    dataset: TrajectoryDataset,
    settings: FitSettings,
    work_dir: Path,
    device: torch.device | str = "cpu",
    sample_ids: Callable[[list[int]], list[str]] | None = None,
) -> FitResult:
    """Train ``model`` for ``settings.total_steps`` global steps, resuming from ``work_dir`` if it can.

    Every process reads the checkpoint; only rank 0 writes checkpoint and logs.
    """
    device = torch.device(device)
    rank, world = dist_info()
    s = settings
    work_dir = Path(work_dir)
    ckpt_path = work_dir / CHECKPOINT
    model.to(device)
    opt, sched = make_optimizer(model, s.lr, s.total_steps, s.warmup_steps)
    start = 0
    if ckpt_path.is_file():
        state = load_resume(ckpt_path, device)
        if state["total_steps"] != s.total_steps or state["batch_size"] != s.batch_size:
            raise UserError(
                f"checkpoint {ckpt_path} is of another schedule ({state['total_steps']} steps, batch "
                f"{state['batch_size']}); delete it to start over"
            )
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"])
        start = int(state["step"])
        log.info("resuming from %s at step %d of %d", ckpt_path, start, s.total_steps)
    if rank == 0:
        work_dir.mkdir(parents=True, exist_ok=True)
        _truncate_log(work_dir / STEP_LOG, start)
    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    sampler = ResumableBatchSampler(len(dataset), s.batch_size, s.seed, start, s.total_steps, rank, world)
    loader = DataLoader(
        dataset,
        batch_sampler=sampler,
        num_workers=s.workers,
        pin_memory=device.type == "cuda",
        prefetch_factor=s.prefetch if s.workers else None,
        persistent_workers=False,
        collate_fn=collate,
    )
    decode = batch_decoder(dataset, device)  # encoded frames: decoded here, on the device, per batch
    train_step = make_step(net, opt, sched, s, device, rank, world)
    net.train()
    bar = tqdm(
        total=s.total_steps, initial=start, desc="train", unit="step", disable=rank != 0 or not s.progress
    )
    started, last_loss, done = time.time(), float("nan"), 0
    log_fh = (work_dir / STEP_LOG).open("a") if rank == 0 else None
    board = tensorboard_writer(work_dir / "tensorboard") if rank == 0 else None
    try:
        for step, batch in zip(range(start, s.total_steps), loader, strict=False):
            if s.fault_at_step is not None and step == s.fault_at_step:
                os.kill(os.getpid(), signal.SIGKILL)
            if s.step_delay_s > 0:
                time.sleep(s.step_delay_s)
            t0 = time.time()
            batch = decode(batch) if decode else batch
            lr = opt.param_groups[0]["lr"]
            try:
                value = train_step(batch, step)
            except NonFiniteLossError as err:
                ids = sample_ids(batch["index"].tolist()) if sample_ids else batch["index"].tolist()
                raise UserError(
                    f"train: loss is {err.value} at step {step}; batch samples {ids[:16]}"
                    f"{' ...' if len(ids) > 16 else ''}; the last good checkpoint {ckpt_path} is kept "
                    "(lower train.base_lr or check those samples)"
                ) from None
            last_loss, done = value, done + 1
            rate = s.batch_size / max(time.time() - t0, 1e-9)
            bar.set_postfix(loss=f"{value:.3f}", lr=f"{lr:.2e}", samples_s=f"{rate:.0f}")
            bar.update(1)
            if log_fh is not None and (step % s.log_every == 0 or step + 1 == s.total_steps):
                row = {
                    "step": step,
                    "epoch": step // sampler.steps_per_epoch,
                    "loss": value,
                    "lr": lr,
                    "samples_per_s": round(rate, 2),
                    "time": round(time.time(), 3),
                }
                log_fh.write(json.dumps(row) + "\n")
                log_fh.flush()
                if board is not None:
                    board.add_scalar("train/loss", value, step)
                    board.add_scalar("train/lr", lr, step)
                    board.add_scalar("train/samples_per_s", rate, step)
            nxt = step + 1
            if rank == 0 and (nxt % s.checkpoint_every == 0 or nxt == s.total_steps):
                save_checkpoint(
                    ckpt_path,
                    {
                        "model": model.state_dict(),
                        "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict(),
                        "rng": rng_state(),
                        "step": nxt,
                        "total_steps": s.total_steps,
                        "batch_size": s.batch_size,
                        "settings": asdict(s),
                    },
                )
            if world > 1 and nxt % s.checkpoint_every == 0:
                dist.barrier()
    finally:
        bar.close()
        if log_fh is not None:
            log_fh.close()
        if board is not None:
            board.close()
    seconds = time.time() - started
    return FitResult(
        steps=s.total_steps,
        resumed_from=start,
        final_loss=last_loss,
        samples_per_s=done * s.batch_size / max(seconds, 1e-9),
        seconds=seconds,
    )


@torch.no_grad()
def predict(
    model: nn.Module,
    dataset: TrajectoryDataset,
    batch: int,
    device: torch.device | str = "cpu",
    workers: int = 0,
) -> np.ndarray:
    """(N, T, 2) predicted waypoints of every sample, in dataset order."""
    device = torch.device(device)
    model.to(device).eval()
    loader = DataLoader(
        dataset,
        batch_size=batch,
        shuffle=False,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=device.type == "cuda",
    )
    decode = batch_decoder(dataset, device)
    out = []
    for b in tqdm(loader, desc="predict", unit="batch", leave=False):
        b = decode(b) if decode else b
        images = b["images"].to(device).float().div_(255.0)
        out.append(model(images, b["action"].to(device), b["kin"].to(device)).float().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, dataset.target.shape[1], 2), np.float32)
