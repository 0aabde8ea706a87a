"""Shared pieces of the model/train/evaluate tests: a tiny in-memory dataset, a tiny fit, a test world.

Run as a script (``python tests/_train_helpers.py fit|ddp|ddp-sgd <work_dir> <steps> [fault] [micro]``) it
trains the tiny model, so tests can SIGKILL it or run it under torchrun.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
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

    def __init__(self, params, lr: float, replay: list[list[torch.Tensor]] | None = None) -> None:
        super().__init__(params, lr=lr)
        self.grads: list[list[torch.Tensor]] = []
        self.weights: list[list[torch.Tensor]] = []  # the weights each gradient was taken at
        self.replay = replay

    def params(self) -> list[torch.Tensor]:
        return [p for g in self.param_groups for p in g["params"]]

    def zero_grad(self, set_to_none: bool = True) -> None:
        """The loop calls this first in every step: with ``replay``, the step starts from the replayed
        run's weights of that step, so the two runs' gradients are compared at the same weights."""
        if self.replay is not None and len(self.grads) < len(self.replay):
            with torch.no_grad():
                for p, w in zip(self.params(), self.replay[len(self.grads)], strict=True):
                    p.copy_(w)
        super().zero_grad(set_to_none=set_to_none)

    def step(self, closure=None):
        self.weights.append([p.detach().clone() for p in self.params()])
        self.grads.append([p.grad.detach().clone() for p in self.params()])
        return super().step(closure)


def with_sgd(lr: float, replay: list[list[torch.Tensor]] | None = None):
    """A ``loop.make_optimizer`` stand-in: RecordingSGD under the loop's own cosine schedule."""

    def make(model, _lr, total_steps, warmup_steps=0):
        opt = RecordingSGD(model.parameters(), lr, replay)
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
    replay: Path | None = None,
) -> TrajectoryModel:
    """Seeded tiny model + data, one thread: the same numbers in every process.

    ``sgd``: the loop as it is but with plain SGD (``with_sgd``); every step's reduced gradients and the
    weights they were taken at are saved to ``work/grads.pt`` and ``work/weights.pt`` (rank 0).
    ``replay``: another run's ``weights.pt``, each step started from its weights of that step."""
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
    names = [name for name, _ in model.named_parameters()]
    reference = None if replay is None else [[w[n] for n in names] for w in torch.load(replay)]
    original, loop.make_optimizer = loop.make_optimizer, with_sgd(lr, reference)
    try:
        loop.fit(model, tiny_dataset(size=size), settings, work)
        opt = loop.make_optimizer.opt
    finally:
        loop.make_optimizer = original
    if int(os.environ.get("RANK", "0")) == 0:
        torch.save([dict(zip(names, g, strict=True)) for g in opt.grads], work / "grads.pt")
        torch.save([dict(zip(names, w, strict=True)) for w in opt.weights], work / "weights.pt")
    return model


def tiny_log() -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Two sessions of 10 Hz states (8 s and 2 s), frames every 1 s of front and left."""
    ego, frames = [], []
    for sid, n in (("a", 80), ("b", 20)):
        t = np.arange(n) / 10.0
        ego.append(
            pd.DataFrame(
                {
                    "session_id": sid,
                    "state_index": np.arange(n, dtype=np.int32),
                    "timestamp_s": t,
                    "lat": 52.5,
                    "lon": 13.4,
                    "x": 10 * t,
                    "y": 0.0,
                    "heading": 0.0,
                    "speed_mps": 10.0,
                    "accel_mps2": 0.0,
                    "jerk_mps3": 0.0,
                    "road_type": "urban",
                }
            )
        )
        for s in range(0, n, 10):
            for cam in ("front", "left"):
                if sid == "a" and s == 30 and cam == "left":
                    continue  # one frame state lacks the left camera
                frames.append(
                    {"session_id": sid, "state_index": s, "camera": cam, "path": f"{sid}/{cam}/{s}"}
                )
    sessions = pd.DataFrame(
        {
            "session_id": ["a", "b"],
            "road_surface": ["dry", "wet"],
            "start_time_utc": pd.to_datetime(["2024-06-01 12:00", "2024-06-01 23:30"], utc=True),
        }
    )
    return pd.concat(ego, ignore_index=True), sessions, pd.DataFrame(frames)


def tiny_labels(frames: pd.DataFrame, unlabelled: set) -> pd.DataFrame:
    keys = frames.drop_duplicates(["session_id", "state_index"])
    status = [
        "unlabelled" if (s, i) in unlabelled else "labelled"
        for s, i in zip(keys.session_id, keys.state_index, strict=True)
    ]
    return pd.DataFrame(
        {
            "session_id": keys.session_id.to_numpy(),
            "state_index": keys.state_index.to_numpy().astype(np.int32),
            "status": status,
            "reason": ["no lane match" if s != "labelled" else "" for s in status],
            "action": "lane_keep",
            "action_distance_m": np.nan,
            "action_angle_deg": np.nan,
            "lane_sequence_id": "q",
            "match_score": 1.0,
        }
    )


def fixture_labels(source: Path, dense: Path) -> pd.DataFrame:
    """Labels of the contract's columns from the generator's true maneuvers (every 7th frame unlabelled), for
    the log's frame states and the held-out sessions' dense ones (label labels every 10 Hz state)."""
    from e2e_scale.training import samples

    frames = pd.concat(
        [pd.read_parquet(source / "frames.parquet"), pd.read_parquet(dense / "frames.parquet")]
    )
    frames = frames.drop_duplicates(["session_id", "state_index"])
    man = pd.read_parquet(source / "ground_truth" / "maneuvers.parquet")
    rows = []
    for i, (sid, st) in enumerate(zip(frames.session_id, frames.state_index, strict=True)):
        m = man[(man.session_id == sid) & (man.start_state >= st) & (man.start_state <= st + 50)]
        act, dist, ang = "lane_keep", np.nan, np.nan
        if len(m):
            k = m.iloc[0]
            act = "turn" if k.kind.startswith("turn") else k.kind
            dist, ang = (k.start_state - st) * 1.0, (k.angle_deg if act == "turn" else 0.0)
        unl = i % 7 == 3
        rows.append(
            (
                sid,
                st,
                "unlabelled" if unl else "labelled",
                "no match" if unl else "",
                "lane_keep" if unl else act,
                np.nan if unl else dist,
                np.nan if unl else ang,
                "q",
                1.0,
            )
        )
    table = pd.DataFrame(rows, columns=list(samples.LABEL_COLUMNS)).astype({"state_index": "int32"})
    unlabelled = table["status"] == "unlabelled"
    table["match_margin"] = np.where(unlabelled, np.nan, 1.0)  # the label contract's confidence columns
    table["reason_category"] = np.where(unlabelled, "no_path", "")
    table["reason_value"] = np.nan
    return table


def tiny_world(tmp_path_factory) -> Iterator[tuple[Path, list[str]]]:
    """The test world up to held-out-frames, with labels from its true maneuvers (label's identity swapped
    while it lasts): (root, its overrides), as a generator a module fixture yields from."""
    import json

    import pytest
    from hydra import compose, initialize_config_dir

    from e2e_scale.cli import main
    from e2e_scale.config import CONFIG_DIR
    from e2e_scale.stages import registry
    from e2e_scale.store import BuildResult, publish

    root = tmp_path_factory.mktemp("world")
    common = ["profile=test", f"paths.root={root}"]
    for stage in ("generate", "validate", "split", "make-splits", "held-out-frames"):
        assert main([stage, *common]) == 0, stage
    mp = pytest.MonkeyPatch()
    mp.setattr(registry.get("label"), "identity", lambda cfg: (cfg.run_name, {"fixture": 1}))
    registry.forget()
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("train", overrides=common)
    source = Path(
        json.loads((registry.artifact_for("validate", cfg).path / "manifest.json").read_text())["summary"][
            "source"
        ]
    )
    labels = fixture_labels(source, registry.artifact_for("held-out-frames", cfg).path)

    def write(tmp: Path) -> BuildResult:
        labels.to_parquet(tmp / "labels.parquet", index=False)
        return BuildResult()

    publish(registry.artifact_for("label", cfg), "", write)
    try:
        yield root, common
    finally:  # also when a caller closes the generator early (test_closed_loop drives it by hand)
        mp.undo()
        registry.forget()


#: overrides of a train/evaluate run small enough for a test
TINY_ARGS = [
    "dataset=0.0625h",
    "model.planner_width=64",
    "train.batch_size=8",
    "train.checkpoint_every=2",
    "train.progress=false",
    "evaluate.figure_samples=3",
]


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
