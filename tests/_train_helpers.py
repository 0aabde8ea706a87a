"""Shared pieces of the model/train/evaluate tests: a tiny in-memory dataset, a tiny fit, a test world.

Run as a script (``python tests/_train_helpers.py fit|ddp|ddp-sgd <work_dir> <steps> [fault] [micro]``) it
trains the tiny model, so tests can SIGKILL it or run it under torchrun.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from e2e_scale.model.network import ModelSpec, TrajectoryModel  # noqa: E402
from e2e_scale.training import loop  # noqa: E402
from e2e_scale.training.data import TrajectoryDataset  # noqa: E402
from e2e_scale.training.samples import SampleSet  # noqa: E402

SGD_LR = 1e-3  # the DDP test's SGD step size [1]
# The DDP test's frames [px]: ResNet-18's last stage then sees 4x2 cells, so a 2-sample chunk's batch-norm
# statistics are taken over 16 values. At 32x16 it sees 1x1: two values whose variance can be ~0, where
# a 1e-7 change in the weights moves the next step's gradients by half their size.
SGD_SIZE = (128, 64)
TINY = ModelSpec(planner_width=64, token_dim=512, heads=4)
ACTIONS = ["lane_keep", "lane_change_left", "lane_change_right", "turn"]


def tiny_samples(n: int = 8, seed: int = 0, size: tuple[int, int] = (32, 16)) -> tuple[SampleSet, list]:
    """n samples with random images, actions and smooth targets that depend on the inputs."""
    rng = np.random.default_rng(seed)
    action = [ACTIONS[i % 4] for i in range(n)]
    v = rng.uniform(2, 20, n)
    table = pd.DataFrame(
        {
            "session_id": [f"s{i // 4}" for i in range(n)],
            "state_index": np.arange(n, dtype=np.int32) * 10,
            "action": action,
            "action_distance_m": [np.nan if a == "lane_keep" else 15.0 + i for i, a in enumerate(action)],
            "action_angle_deg": [
                90.0 if a == "turn" else (0.0 if a != "lane_keep" else np.nan) for a in action
            ],
            "speed_mps": v,
            "accel_mps2": rng.normal(0, 0.5, n),
            "jerk_mps3": rng.normal(0, 0.2, n),
        }
    )
    t = np.arange(1, 16) / 5.0
    lateral = np.array(
        [{"lane_change_left": 1.0, "lane_change_right": -1.0, "turn": 3.0}.get(a, 0.0) for a in action]
    )
    wp = np.stack([v[:, None] * t, lateral[:, None] * t**2 / 3.0], axis=-1).astype(np.float32)
    frames = [rng.integers(0, 255, (1, size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]
    return SampleSet(table, wp, {}), frames


def tiny_dataset(n: int = 8, seed: int = 0, size: tuple[int, int] = (32, 16)) -> TrajectoryDataset:
    s, frames = tiny_samples(n, seed, size)
    return TrajectoryDataset(s, frames, TINY.distance_bins_m)


class RecordingSGD(torch.optim.SGD):
    """Plain SGD that keeps a copy of the gradients it was given at every step (the reduced ones under DDP).

    Adam divides each update by the gradient's running magnitude, so a near-zero gradient that two summation
    orders round differently becomes a full-size update of either sign; SGD keeps an update proportional to
    its gradient, so two paths that compute the same gradients stay close however the rounding falls."""

    def __init__(self, params, lr: float) -> None:
        super().__init__(params, lr=lr)
        self.grads: list[list[torch.Tensor]] = []

    def step(self, closure=None):
        self.grads.append([p.grad.detach().clone() for g in self.param_groups for p in g["params"]])
        return super().step(closure)


def with_sgd(lr: float):
    """A ``loop.make_optimizer`` stand-in: RecordingSGD under the loop's own cosine schedule."""

    def make(model, _lr, total_steps, warmup_steps=0):
        opt = RecordingSGD(model.parameters(), lr)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: loop.cosine_factor(s, total_steps, warmup_steps)
        )
        make.opt = opt
        return opt, sched

    return make


def run_fit(
    work: Path,
    steps: int,
    fault: int | None = None,
    micro: int | None = None,
    batch: int = 4,
    lr: float = 1e-3,
    sgd: bool = False,
    size: tuple[int, int] = (32, 16),
) -> TrajectoryModel:
    """Seeded tiny model + data, one thread: the same numbers in every process.

    ``sgd``: the loop as it is but with plain SGD (``with_sgd``); every step's reduced gradients are saved
    to ``work/grads.pt`` (rank 0)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = TrajectoryModel(TINY)
    settings = loop.FitSettings(
        batch_size=batch,
        total_steps=steps,
        lr=lr,
        seed=0,
        micro_batch=micro,
        checkpoint_every=3,
        fault_at_step=fault,
        progress=False,
    )
    if not sgd:
        loop.fit(model, tiny_dataset(size=size), settings, work)
        return model
    original, loop.make_optimizer = loop.make_optimizer, with_sgd(lr)
    try:
        loop.fit(model, tiny_dataset(size=size), settings, work)
        grads = loop.make_optimizer.opt.grads
    finally:
        loop.make_optimizer = original
    names = [name for name, _ in model.named_parameters()]
    if int(os.environ.get("RANK", "0")) == 0:
        torch.save([dict(zip(names, g, strict=True)) for g in grads], work / "grads.pt")
    return model


if __name__ == "__main__":
    cmd, work, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    fault = int(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[4] != "-" else None
    micro = int(sys.argv[5]) if len(sys.argv) > 5 else None
    if cmd == "fit":
        run_fit(work, steps, fault, micro)
    elif cmd in ("ddp", "ddp-sgd"):
        import torch.distributed as dist

        dist.init_process_group("gloo")
        if cmd == "ddp-sgd":
            model = run_fit(work, steps, None, micro, lr=SGD_LR, sgd=True, size=SGD_SIZE)
        else:
            model = run_fit(work, steps, None, micro)
        if dist.get_rank() == 0:
            torch.save(model.state_dict(), work / f"final-{os.environ['WORLD_SIZE']}.pt")
        dist.destroy_process_group()
