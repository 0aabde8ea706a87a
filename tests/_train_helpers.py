"""Shared pieces of the model/train/evaluate tests: a tiny in-memory dataset, a tiny fit, a test world.

Run as a script (``python tests/_train_helpers.py fit <work_dir> <steps> [fault_step] [micro]``) it trains
the tiny model, so tests can SIGKILL it or run it under torchrun.
"""

from __future__ import annotations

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


def tiny_dataset(n: int = 8, seed: int = 0) -> TrajectoryDataset:
    s, frames = tiny_samples(n, seed)
    return TrajectoryDataset(s, frames, TINY.distance_bins_m)


def run_fit(
    work: Path,
    steps: int,
    fault: int | None = None,
    micro: int | None = None,
    batch: int = 4,
    lr: float = 1e-3,
) -> TrajectoryModel:
    """Seeded tiny model + data, one thread: the same numbers in every process."""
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
    loop.fit(model, tiny_dataset(), settings, work)
    return model


if __name__ == "__main__":
    import os

    cmd, work, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    fault = int(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[4] != "-" else None
    micro = int(sys.argv[5]) if len(sys.argv) > 5 else None
    if cmd == "fit":
        run_fit(work, steps, fault, micro)
    elif cmd == "ddp":
        import torch.distributed as dist

        dist.init_process_group("gloo")
        model = run_fit(work, steps, None, micro)
        if dist.get_rank() == 0:
            torch.save(model.state_dict(), work / f"final-{os.environ['WORLD_SIZE']}.pt")
        dist.destroy_process_group()
